"""Sensor wrappers: each one's effect exactly, on a stub env whose observations are known in advance."""

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from ldvrl_bench.sim import EnvConfig
from ldvrl_bench.sim.wrappers import ActionLatency, BoxNoise, FrameDrop, StereoDepthNoise, wrap
from ldvrl_runtime.actions import Action
from ldvrl_runtime.frames import NO_BOX

N, H, W = 5, 72, 128


class StubEnv(gym.Env[dict[str, np.ndarray], Any]):
    """Returns the same observation every step (``depth`` and ``box`` set by the test) and logs actions."""

    def __init__(self, depth: np.ndarray | None = None, box: np.ndarray | None = None) -> None:
        self.config = EnvConfig()
        self.depth = np.full((N, H, W), 10.0, np.float32) if depth is None else depth
        self.box = np.array([60.0, 30.0, 70.0, 40.0], np.float32) if box is None else box
        self.observation_space = spaces.Dict({
            "depth_frames": spaces.Box(0.0, self.config.max_depth_m, (N, H, W), np.float32),
            "bounding_box": spaces.Box(-1.0, 128.0, (4,), np.float32)})
        self.action_space = spaces.Discrete(8)
        self.applied: list[int] = []

    def obs(self) -> dict[str, np.ndarray]:
        return {"depth_frames": self.depth.copy(), "bounding_box": self.box.copy()}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.obs(), {}

    def step(self, action):
        self.applied.append(int(action))
        return self.obs(), 0.0, False, False, {}


def test_depth_noise_grows_with_distance_squared():
    depth = np.full((N, H, W), 10.0, np.float32)
    depth[:, :, 64:] = 2.0
    env = StereoDepthNoise(StubEnv(depth), k_per_m=0.005, hole_fraction=0.0, edge_hole_fraction=0.0)
    d = env.reset(seed=7)[0]["depth_frames"]
    far, near = d[:, :, :64] - 10.0, d[:, :, 64:] - 2.0
    # sigma = k z^2: 0.5 m at 10 m, 0.02 m at 2 m; 23,040 samples each: the sd estimate is within 3%
    assert abs(far.std() - 0.5) < 0.015 and abs(near.std() - 0.02) < 0.0006
    assert abs(far.mean()) < 0.02 and abs(near.mean()) < 0.0008
    assert not (d == 0.0).any()  # no holes asked for, none given


def test_depth_at_the_clip_range_stays_and_noise_stays_in_range():
    depth = np.full((N, H, W), 20.0, np.float32)  # max_depth_m: the sky
    depth[:, :10] = 19.5  # noise of sd 1.9 m here: clipped at 20
    env = StereoDepthNoise(StubEnv(depth), hole_fraction=0.0, edge_hole_fraction=0.0)
    d = env.reset(seed=0)[0]["depth_frames"]
    assert (d[:, 10:] == 20.0).all()
    assert d.max() <= 20.0 and d.min() >= 0.0 and (d[:, :10] != 19.5).any()


def test_holes_read_zero_at_the_stated_rate_and_max_when_asked():
    env = StereoDepthNoise(StubEnv(), k_per_m=0.0, hole_fraction=0.1, edge_hole_fraction=0.0)
    d = env.reset(seed=3)[0]["depth_frames"]
    holes = d == 0.0
    assert abs(holes.mean() - 0.1) < 0.006  # binomial sd 0.0014 over 46,080 pixels: 4 sd
    assert (d[~holes] == 10.0).all()
    d_max = StereoDepthNoise(StubEnv(), k_per_m=0.0, hole_fraction=0.1, edge_hole_fraction=0.0,
                             hole_value="max").reset(seed=3)[0]["depth_frames"]
    assert ((d_max == 20.0) == holes).all()  # same stream, same holes, other value
    with pytest.raises(ValueError, match="hole_value"):
        StereoDepthNoise(StubEnv(), hole_value="nan")


def test_edge_holes_fall_exactly_on_depth_jumps():
    depth = np.full((N, H, W), 5.0, np.float32)
    depth[:, :, 64:] = 15.0  # a 10 m jump between columns 63 and 64
    depth[:, :, 100:] = 15.5  # a 0.5 m step: under the 1 m edge threshold
    env = StereoDepthNoise(StubEnv(depth), k_per_m=0.0, hole_fraction=0.0, edge_hole_fraction=1.0)
    d = env.reset(seed=1)[0]["depth_frames"]
    assert (d[:, :, 64] == 0.0).all()
    rest = np.delete(d, 64, axis=2)
    assert not (rest == 0.0).any()


def test_noise_is_reproducible_from_the_reset_seed():
    a = StereoDepthNoise(StubEnv()).reset(seed=11)[0]["depth_frames"]
    b = StereoDepthNoise(StubEnv()).reset(seed=11)[0]["depth_frames"]
    c = StereoDepthNoise(StubEnv()).reset(seed=12)[0]["depth_frames"]
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_box_jitter_never_leaves_the_image_and_keeps_a_box():
    env = BoxNoise(StubEnv(box=np.array([0.0, 0.0, 3.0, 72.0], np.float32)), jitter_px=50.0, miss_prob=0.0)
    env.reset(seed=0)
    for _ in range(500):
        b = env.step(0)[0]["bounding_box"]
        assert 0.0 <= b[0] < b[2] <= W and 0.0 <= b[1] < b[3] <= H, b


def test_box_jitter_has_the_stated_spread_and_zero_jitter_changes_nothing():
    box = np.array([60.0, 30.0, 70.0, 40.0], np.float32)
    env = BoxNoise(StubEnv(box=box), jitter_px=2.0, miss_prob=0.0)
    env.reset(seed=0)
    errs = np.array([env.step(0)[0]["bounding_box"] - box for _ in range(2000)])
    assert abs(errs.std() - 2.0) < 0.1 and abs(errs.mean()) < 0.1  # 8,000 draws, far from every edge
    same = BoxNoise(StubEnv(box=box), jitter_px=0.0, miss_prob=0.0)
    assert np.array_equal(same.reset(seed=0)[0]["bounding_box"], box)


def test_a_missed_detection_gives_no_box_and_no_box_stays_no_box():
    env = BoxNoise(StubEnv(), jitter_px=1.0, miss_prob=1.0)
    assert np.array_equal(env.reset(seed=0)[0]["bounding_box"], NO_BOX)
    gone = BoxNoise(StubEnv(box=NO_BOX.copy()), jitter_px=5.0, miss_prob=0.0)
    assert np.array_equal(gone.reset(seed=0)[0]["bounding_box"], NO_BOX)
    some = BoxNoise(StubEnv(), jitter_px=0.0, miss_prob=0.2)
    some.reset(seed=0)
    missed = np.mean([some.step(0)[0]["bounding_box"][0] == -1.0 for _ in range(2000)])
    assert abs(missed - 0.2) < 0.036  # binomial sd 0.009: 4 sd


def _indexed_frames() -> np.ndarray:
    return np.stack([np.full((H, W), float(i + 1), np.float32) for i in range(N)])  # frame i reads i + 1


def test_a_dropped_frame_repeats_the_previous_frame():
    every = FrameDrop(StubEnv(_indexed_frames()), drop_prob=1.0)
    d = every.reset(seed=0)[0]["depth_frames"]
    assert (d == 1.0).all()  # each frame repeats the one before it, back to the oldest (never dropped)
    none = FrameDrop(StubEnv(_indexed_frames()), drop_prob=0.0)
    assert np.array_equal(none.reset(seed=0)[0]["depth_frames"], _indexed_frames())
    some = FrameDrop(StubEnv(_indexed_frames()), drop_prob=0.3)
    some.reset(seed=0)
    n_drops = 0
    for _ in range(400):
        d = some.step(0)[0]["depth_frames"][:, 0, 0]
        assert d[0] == 1.0
        for i in range(1, N):
            assert d[i] in (i + 1.0, d[i - 1])  # itself, or a repeat of the frame before
            n_drops += d[i] != i + 1.0
    assert abs(n_drops / (400 * (N - 1)) - 0.3) < 0.05


def test_action_latency_delays_by_exactly_one_step():
    stub = StubEnv()
    env = ActionLatency(stub)
    env.reset(seed=0)
    for a in (2, 5, 6, 0):
        env.step(a)
    assert stub.applied == [int(Action.HOVER), 2, 5, 6]
    env.reset(seed=1)  # nothing carries over from the last episode
    env.step(3)
    assert stub.applied[-1] == int(Action.HOVER)
    with pytest.raises(ValueError):
        env.step(8)


def test_wrap_applies_in_order_and_names_an_unknown_wrapper():
    env = wrap(StubEnv(), (("box_noise", {"miss_prob": 1.0}), ("action_latency", {})))
    assert isinstance(env, ActionLatency) and isinstance(env.env, BoxNoise)
    with pytest.raises(ValueError, match="unknown wrapper 'blur'.*action_latency"):
        wrap(StubEnv(), (("blur", {}),))


def test_wrappers_fly_the_real_env():
    from ldvrl_bench.sim.env import TrackingEnv

    env = wrap(TrackingEnv(EnvConfig(n_obstacles=0)), (("stereo_depth", {}), ("frame_drop", {}),
                                                       ("box_noise", {}), ("action_latency", {})))
    obs, _ = env.reset(seed=5)
    assert obs["depth_frames"].shape == (N, H, W) and obs["depth_frames"].dtype == np.float32
    obs, _, _, _, info = env.step(int(Action.HOVER))
    assert info["step"] == 1
    env.close()
