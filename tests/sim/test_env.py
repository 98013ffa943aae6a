import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import ldvrl_bench
from ldvrl_bench.sim import TrackingEnv
from ldvrl_runtime import NO_BOX, Action

# a quick world for unit tests: few obstacles, ideal velocity response so that motion is exact
QUICK = dict(n_obstacles=4, velocity_time_constant_s=0.0, yaw_time_constant_s=0.0, random_start=False)


@pytest.fixture
def env():
    e = TrackingEnv(**QUICK)
    yield e
    e.close()


def test_gymnasium_make_builds_the_registered_env():
    e = gym.make(ldvrl_bench.ENV_ID, n_obstacles=3)
    try:
        assert e.unwrapped.config.n_obstacles == 3
        obs, _ = e.reset(seed=0)
        assert set(obs) == {"depth_frames", "bounding_box"}
    finally:
        e.close()


def test_check_env_passes():
    e = TrackingEnv(n_obstacles=4, render_mode="rgb_array")
    try:
        check_env(e, skip_render_check=False)
    finally:
        e.close()


def test_observation_layout(env):
    obs, info = env.reset(seed=0)
    assert obs["depth_frames"].shape == (5, 72, 128) and obs["depth_frames"].dtype == np.float32
    assert obs["bounding_box"].shape == (4,) and obs["bounding_box"].dtype == np.float32
    assert info["target_visible"]
    assert env.observation_space.contains(obs)
    x1, y1, x2, y2 = obs["bounding_box"]
    assert 0 <= x1 < x2 <= 128 and 0 <= y1 < y2 <= 72


@pytest.mark.parametrize("mode,keys", [
    ("rgb", {"rgb_frames", "bounding_box"}),
    ("depth+rgb", {"depth_frames", "rgb_frames", "bounding_box"}),
    ("full", {"depth_frames", "rgb_frames", "seg_frames", "bounding_box"}),
])
def test_observation_modes(mode, keys):
    e = TrackingEnv(obs_mode=mode, **QUICK)
    try:
        obs, _ = e.reset(seed=1)
        assert set(obs) == keys
        assert e.observation_space.contains(obs)
        if mode == "full":
            seg = obs["seg_frames"][-1]
            ys, xs = np.nonzero(seg == e.target_id)
            assert obs["bounding_box"].tolist() == [xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]
    finally:
        e.close()


def test_same_seed_same_episode():
    def run(seed):
        e = TrackingEnv(**QUICK)
        obs, _ = e.reset(seed=seed)
        frames, rewards = [obs["depth_frames"]], []
        for a in [6, 2, 0, 7, 3, 4, 6]:
            obs, r, *_ = e.step(a)
            frames.append(obs["depth_frames"])
            rewards.append(r)
        e.close()
        return np.stack(frames), rewards

    f1, r1 = run(5)
    f2, r2 = run(5)
    assert np.array_equal(f1, f2) and r1 == r2
    assert np.all(np.isfinite(f1))


def test_random_start_depends_on_seed():
    e = TrackingEnv(n_obstacles=2, random_start=True)
    try:
        _, a = e.reset(seed=1)
        _, b = e.reset(seed=2)
        assert not np.allclose(a["uav_position"], b["uav_position"])
    finally:
        e.close()


def _pose_after(env, action, steps=1):
    env.reset(seed=0)
    _, info0 = env.reset(seed=0)
    p0, yaw0 = info0["uav_position"], info0["uav_yaw"]
    for _ in range(steps):
        _, _, term, trunc, info = env.step(action)
    fwd = np.array([math.cos(yaw0), math.sin(yaw0)])
    right = np.array([math.sin(yaw0), -math.cos(yaw0)])
    d = info["uav_position"] - p0
    return d[:2] @ fwd, d[:2] @ right, d[2], (info["uav_yaw"] - yaw0 + math.pi) % (2 * math.pi) - math.pi


@pytest.mark.parametrize("action,expect", [
    (Action.MOVE_RIGHT, "right"),
    (Action.MOVE_LEFT, "left"),
    (Action.TURN_RIGHT, "yaw_right"),
    (Action.TURN_LEFT, "yaw_left"),
    (Action.MOVE_UP, "up"),
    (Action.MOVE_DOWN, "down"),
    (Action.MOVE_FORWARD, "forward"),
    (Action.HOVER, "still"),
])
def test_each_action_moves_the_uav_the_right_way(env, action, expect):
    fwd, right, up, dyaw = _pose_after(env, int(action))
    cfg = env.config
    step = cfg.speeds.horizontal_mps * cfg.action_duration_s
    vstep = cfg.speeds.vertical_mps * cfg.action_duration_s
    turn = math.radians(cfg.speeds.yaw_rate_dps) * cfg.action_duration_s
    want = {"forward": (step, 0, 0, 0), "right": (0, step, 0, 0), "left": (0, -step, 0, 0),
            "up": (0, 0, vstep, 0), "down": (0, 0, -vstep, 0), "yaw_right": (0, 0, 0, -turn),
            "yaw_left": (0, 0, 0, turn), "still": (0, 0, 0, 0)}[expect]
    assert (fwd, right, up, dyaw) == pytest.approx(want, abs=1e-6)


def test_velocity_lag_slows_the_response():
    e = TrackingEnv(n_obstacles=0, random_start=False, velocity_time_constant_s=0.7)
    try:
        _, info0 = e.reset(seed=0)
        _, _, _, _, info = e.step(int(Action.MOVE_UP))
        climbed = info["uav_position"][2] - info0["uav_position"][2]
        assert 0.05 < climbed < 0.5 * e.config.speeds.vertical_mps * e.config.action_duration_s
    finally:
        e.close()


@pytest.mark.parametrize("bad", [8, -1, 1.5, "6", True, None, np.array([1, 2])])
def test_bad_actions_raise_value_error(env, bad):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(bad)


def test_numpy_integer_actions_are_accepted(env):
    env.reset(seed=0)
    env.step(np.int64(7))
    env.step(np.array(6))


def test_flying_into_the_ground_is_a_collision(env):
    env.reset(seed=0)
    for _ in range(20):
        _, r, term, trunc, info = env.step(int(Action.MOVE_DOWN))
        if term:
            break
    assert term and not trunc
    assert info["outcome"] == "collision" and r == -1.0 and not info["is_success"]


def test_turning_away_loses_the_target(env):
    env.reset(seed=0)
    for _ in range(20):
        obs, r, term, trunc, info = env.step(int(Action.TURN_LEFT))
        if term:
            break
    assert term and info["outcome"] == "lost"
    assert np.array_equal(obs["bounding_box"], NO_BOX) and r == -1.0


def test_following_the_target_succeeds_after_success_steps():
    from ldvrl_bench.agents.baselines import ServoPolicy

    e = TrackingEnv(success_steps=6, **QUICK)
    pol = ServoPolicy()
    try:
        obs, _ = e.reset(seed=0)
        for step in range(1, 7):
            obs, r, term, trunc, info = e.step(pol(obs))
            assert term == (step == 6)
        assert info["is_success"] and info["outcome"] == "success" and info["visible_streak"] == 6
    finally:
        e.close()


def test_truncated_at_max_steps():
    e = TrackingEnv(max_steps=8, success_steps=8, lost_after_steps=50, **QUICK)
    try:
        e.reset(seed=0)
        for _ in range(1, 9):
            _, r, term, trunc, info = e.step(int(Action.TURN_LEFT))
            assert not term
        assert trunc and info["outcome"] == "truncated"
        with pytest.raises(RuntimeError, match="reset"):
            e.step(7)
    finally:
        e.close()


def test_rewards_are_bounded_over_random_play():
    e = TrackingEnv(n_obstacles=20)
    rng = np.random.default_rng(0)
    try:
        e.reset(seed=3)
        for _ in range(150):
            obs, r, term, trunc, _ = e.step(int(rng.integers(8)))
            assert -1.0 <= r <= 1.0
            assert np.all(np.isfinite(obs["depth_frames"]))
            if term or trunc:
                e.reset()
    finally:
        e.close()


def test_render_gives_a_chase_view_and_top_view():
    for view in ("chase", "top"):
        e = TrackingEnv(render_mode="rgb_array", render_view=view, **QUICK)
        try:
            e.reset(seed=0)
            img = e.render()
            assert img.shape == (240, 320, 3) and img.dtype == np.uint8 and img.std() > 1
        finally:
            e.close()


def test_new_world_per_episode_when_world_seed_is_none():
    e = TrackingEnv(world_seed=None, n_obstacles=6)
    try:
        e.reset(seed=0)
        a = [(o.x, o.y) for o in e.world.obstacles]
        e.reset(seed=1)
        b = [(o.x, o.y) for o in e.world.obstacles]
        assert a != b
    finally:
        e.close()


def test_env_config_frame_spec_matches_observations(env):
    obs, _ = env.reset(seed=0)
    spec = env.frame_spec
    assert obs["depth_frames"].max() <= spec.max_depth_m


def test_starting_state_is_8_m_behind_2_m_up_facing_the_target(env):
    _, info = env.reset(seed=0)  # random_start=False: the target starts on the path's first, 50 m leg
    path = env.path
    start = path.position(0.0)
    assert info["uav_position"] == pytest.approx([start[0], start[1], 2.0])
    # 8 m behind, and the target drove 1.5 m/s * 0.5 s on while the first frames were captured
    assert info["target_distance_m"] == pytest.approx(8.0 + 0.75)
    to_target = info["target_position"][:2] - info["uav_position"][:2]
    assert info["uav_yaw"] == pytest.approx(math.atan2(to_target[1], to_target[0]))
    assert info["uav_yaw"] == pytest.approx(path.heading(0.0))
    assert info["step"] == 0 and info["outcome"] == "running" and not info["collided_at_reset"]


def test_step_before_reset_is_a_clear_error():
    e = TrackingEnv(**QUICK)
    try:
        with pytest.raises(RuntimeError, match=r"^step\(\) called with no episode running .*call reset\(\) first$"):
            e.step(7)
    finally:
        e.close()


def test_step_after_close_is_a_clear_error_and_reset_reopens(env):
    env.reset(seed=0)
    env.step(7)
    env.close()
    with pytest.raises(RuntimeError) as e:
        env.step(7)
    assert str(e.value) == "step() called after close(): call reset() first (it rebuilds the world)"
    obs, info = env.reset(seed=0)  # a closed env comes back to life
    obs2, r, term, trunc, info = env.step(7)
    assert info["step"] == 1 and obs2["depth_frames"].shape == (5, 72, 128)
    env.close()
    env.close()  # closing twice is harmless


@pytest.mark.slow
def test_make_refuses_more_obstacles_than_the_area_holds():
    with pytest.raises(ValueError, match=r"^n_obstacles=5000 does not fit: the 115 x 100 m area held (\d+) obstacles "
                                         r"\(world seed 0, obstacle_clearance_m 3\)"):
        gym.make(ldvrl_bench.ENV_ID, n_obstacles=5000)
