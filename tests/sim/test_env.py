import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import ldvrl_bench
from ldvrl_bench.sim import TrackingEnv
from ldvrl_runtime import NO_BOX, Action
from ldvrl_runtime.frames import FrameSpec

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


# Episodes described by hashes, run in fresh interpreters: determinism must hold across processes, not only
# within one (where a module-level RNG or a cached world could hide a dependence on what ran before).
EPISODES_SCRIPT = """
import hashlib, json, sys
from ldvrl_bench.sim import TrackingEnv
e = TrackingEnv(n_obstacles=12, world_seed=None, speed_jitter=0.2, mirror_path="random")
def digest(o):
    return hashlib.sha256(o["depth_frames"].tobytes() + o["bounding_box"].tobytes()).hexdigest()
runs = {}
for seed in sys.argv[1:]:
    obs, info = e.reset(seed=int(seed))
    out = {"obs": [digest(obs)], "rewards": [], "pos": [info["uav_position"].tolist()]}
    for a in [6, 2, 0, 7, 3, 4, 6, 1, 5, 6]:
        obs, r, term, trunc, info = e.step(a)
        out["obs"].append(digest(obs)); out["rewards"].append(r); out["pos"].append(info["uav_position"].tolist())
        if term or trunc:
            break
    runs[seed] = out
e.close()
print(json.dumps(runs))
"""


def _episodes_in_a_fresh_process(*seeds):
    import json
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", EPISODES_SCRIPT, *map(str, seeds)], capture_output=True, text=True,
                          timeout=120, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_same_seed_same_episode_across_two_processes():
    """Two fresh interpreters give bit-identical observations, rewards and poses for each seed, with a world
    drawn per reset, speed jitter and a random mirror (every draw of the env's RNG in play); the second
    process runs the seeds in the other order, so an episode does not depend on the one before it."""
    a = _episodes_in_a_fresh_process(5, 6)
    b = _episodes_in_a_fresh_process(6, 5)
    assert a == b
    assert len(a["5"]["obs"]) >= 4 and len(set(a["5"]["obs"])) == len(a["5"]["obs"])  # frames change every step
    assert a["5"]["obs"][0] != a["6"]["obs"][0]  # and the seed matters


def test_same_seed_same_episode_in_one_process():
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
    # the default speeds for 0.5 s with an ideal response: 2 m/s -> 1 m, 1 m/s -> 0.5 m, 45 deg/s -> 22.5 deg
    step, vstep, turn = 1.0, 0.5, math.pi / 8
    want = {"forward": (step, 0, 0, 0), "right": (0, step, 0, 0), "left": (0, -step, 0, 0),
            "up": (0, 0, vstep, 0), "down": (0, 0, -vstep, 0), "yaw_right": (0, 0, 0, -turn),
            "yaw_left": (0, 0, 0, turn), "still": (0, 0, 0, 0)}[expect]
    assert (fwd, right, up, dyaw) == pytest.approx(want, abs=1e-6)


@pytest.mark.parametrize(("action", "world_step"), [
    # after one TurnRight the heading is yaw = -22.5 deg (clockwise from above): cos = 0.9238795, sin = -0.3826834
    (Action.MOVE_FORWARD, (0.9238795, -0.3826834, 0.0)),  # 1 m along (cos, sin)
    (Action.MOVE_RIGHT, (-0.3826834, -0.9238795, 0.0)),  # 1 m along right = (sin, -cos)
    (Action.MOVE_LEFT, (0.3826834, 0.9238795, 0.0)),  # 1 m along (-sin, cos)
    (Action.MOVE_UP, (0.0, 0.0, 0.5)),  # 1 m/s for 0.5 s, whatever the heading
    (Action.MOVE_DOWN, (0.0, 0.0, -0.5)),
    (Action.HOVER, (0.0, 0.0, 0.0)),
])
def test_moves_are_in_the_body_frame_not_the_world_frame(env, action, world_step):
    """The reset heading is yaw 0, where body and world axes coincide: turn first, so that a command applied
    in world axes (or a sign slip in the rotation) moves the UAV somewhere else."""
    env.reset(seed=0)
    _, _, _, _, turned = env.step(int(Action.TURN_RIGHT))
    assert turned["uav_yaw"] == pytest.approx(-math.pi / 8)
    _, _, _, _, moved = env.step(int(action))
    assert moved["uav_position"] - turned["uav_position"] == pytest.approx(world_step, abs=1e-6)
    assert moved["uav_yaw"] == pytest.approx(-math.pi / 8)  # a move does not turn


def test_frames_are_captured_every_0_1_s_through_the_action_oldest_first():
    """The nearest target pixel is the car's rear face, whose planar depth is its x-distance from the camera:
    the target's centre is ``gap`` ahead of the UAV, its rear 1.1 m behind that and the camera 0.4 m ahead of
    the UAV (radius 0.35 + 0.05), so depth = gap - 1.5 m. Frame k (1..5) is captured k x 0.1 s into the step."""
    e = TrackingEnv(obs_mode="full", **QUICK)
    try:
        def rear_depths(obs):
            return [float(d[s == e.target_id].min()) for d, s in zip(obs["depth_frames"], obs["seg_frames"],
                                                                      strict=True)]

        obs, _ = e.reset(seed=0)
        # the reset hover: gap = 8 + 0.15 k (the car drives 1.5 m/s) -> 6.65, 6.80, 6.95, 7.10, 7.25
        assert rear_depths(obs) == pytest.approx([6.65, 6.8, 6.95, 7.1, 7.25], abs=2e-3)
        obs, *_ = e.step(int(Action.MOVE_FORWARD))
        # 2 m/s forward against the car's 1.5: the gap closes 0.05 m a frame from 8.75 -> 7.20 ... 7.00
        assert rear_depths(obs) == pytest.approx([7.2, 7.15, 7.1, 7.05, 7.0], abs=2e-3)
    finally:
        e.close()


def test_velocity_lag_slows_the_response():
    e = TrackingEnv(n_obstacles=0, random_start=False, velocity_time_constant_s=0.7)
    try:
        _, info0 = e.reset(seed=0)
        _, _, _, _, info = e.step(int(Action.MOVE_UP))
        climbed = info["uav_position"][2] - info0["uav_position"][2]
        # 5 substeps of 0.1 s; each closes a = 1 - exp(-0.1 / 0.7) = 0.1331221 of the gap to 1 m/s:
        # v = 0.133122, 0.248523, 0.348561, 0.435282, 0.510458 m/s; climbed = 0.1 * sum = 0.1675946 m
        assert climbed == pytest.approx(0.1675946, abs=1e-6)
    finally:
        e.close()


@pytest.mark.parametrize("bad", [8, -1, 1.5, "6", True, None, np.array([1, 2])])
def test_bad_actions_raise_value_error(env, bad):
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"^action must be an integer in \[0, 7\], got "):
        env.step(bad)


def test_numpy_integer_actions_are_accepted(env):
    """np.int64(7) hovers and a 0-d array(6) moves forward, exactly as the plain ints would."""
    _, info0 = env.reset(seed=0)
    _, _, _, _, hovered = env.step(np.int64(7))
    assert hovered["uav_position"] == pytest.approx(info0["uav_position"])
    _, _, _, _, moved = env.step(np.array(6))
    assert moved["uav_position"] - hovered["uav_position"] == pytest.approx([1.0, 0.0, 0.0])  # 2 m/s x 0.5 s along +x


def _play(env, actions):
    """Step ``actions``; (reward, terminated, truncated, info, obs) of each step, stopping at the episode's end."""
    steps = []
    for a in actions:
        obs, r, term, trunc, info = env.step(int(a))
        steps.append((r, term, trunc, info, obs))
        if term or trunc:
            break
    return steps


# The episode-end rules fire on exactly one step, worked out by hand in the QUICK world (ideal response,
# target on the 50 m first leg heading +x, the UAV 8 m behind it at 2 m altitude, yaw 0).
def test_flying_into_the_ground_is_a_collision_on_step_4(env):
    env.reset(seed=0)
    steps = _play(env, [Action.MOVE_DOWN] * 20)
    # 1 m/s down in 0.1 s substeps from z = 2: the 0.35 m sphere touches the ground (z = 0) at substep 17
    # (z = 2 - 1.7 = 0.3; at substep 16, z = 0.4 is 5 cm clear): substeps 16-20 are step 4
    assert len(steps) == 4
    assert [s[1] for s in steps] == [False, False, False, True] and not any(s[2] for s in steps)
    r, _, _, info, _ = steps[-1]
    assert (r, info["outcome"], info["reward_case"], info["is_success"]) == (-1.0, "collision", "collision", False)
    assert info["uav_position"][2] == pytest.approx(0.3)  # it stays where it hit
    assert [s[3]["uav_position"][2] for s in steps[:3]] == pytest.approx([1.5, 1.0, 0.5])
    with pytest.raises(RuntimeError, match="reset"):
        env.step(7)


def test_leaving_the_area_is_out_of_bounds_on_step_16():
    e = TrackingEnv(lost_after_steps=50, success_steps=100, **QUICK)
    try:
        _, info0 = e.reset(seed=0)
        assert info0["uav_position"][1] == pytest.approx(34.89949494)  # the path's first vertex
        steps = _play(e, [Action.MOVE_LEFT] * 30)
        # left of heading +x is +y; 2 m/s = 0.2 m per substep; y > 50 (the 100 m area's edge) first at
        # substep 76 (34.899 + 15.2 = 50.099): steps 1-15 are substeps 1-75, substep 76 is step 16's first
        assert len(steps) == 16 and [s[1] for s in steps].count(True) == 1
        r, _, _, info, _ = steps[-1]
        assert (r, info["outcome"], info["reward_case"]) == (-1.0, "out_of_bounds", "collision")
        assert info["uav_position"][1] == pytest.approx(50.09949494)
    finally:
        e.close()


def test_leaving_the_area_along_x_is_out_of_bounds_on_step_40():
    """The other axis, the other edge: 8 TurnLefts (8 x 22.5 = 180 deg, facing -x) then MoveForward at 0.2 m per
    substep from x = -26.414: x < -57.5 (the 115 m area's edge) first at substep 156 (-26.414 - 31.2 = -57.614),
    the first substep of forward step 32, i.e. step 40."""
    e = TrackingEnv(lost_after_steps=100, success_steps=100, **QUICK)
    try:
        e.reset(seed=0)
        steps = _play(e, [Action.TURN_LEFT] * 8 + [Action.MOVE_FORWARD] * 40)
        assert steps[7][3]["uav_yaw"] == pytest.approx(math.pi)
        assert len(steps) == 40 and steps[-2][3]["uav_position"][0] == pytest.approx(-57.41421356)
        r, term, _, info, _ = steps[-1]
        assert (term, r, info["outcome"]) == (True, -1.0, "out_of_bounds")
        assert info["uav_position"][0] == pytest.approx(-57.61421356)
    finally:
        e.close()


def test_turning_away_loses_the_target_on_the_first_step_it_is_out_of_view(env):
    env.reset(seed=0)
    steps = _play(env, [Action.TURN_LEFT] * 20)
    # 45 deg/s for 0.5 s = 22.5 deg a step: at 45 deg (step 2) the car, 8.75 m ahead, is at the frame's edge
    # (half the 90 deg FOV); at 67.5 deg (step 3) it is out of view, and with lost_after_steps=1 that step
    # ends the episode, not the next one
    assert [s[3]["target_visible"] for s in steps] == [True, True, False]
    assert [s[1] for s in steps] == [False, False, True]
    assert [s[3]["uav_yaw"] for s in steps] == pytest.approx([math.pi / 8, math.pi / 4, 3 * math.pi / 8])
    r, _, _, info, _ = steps[-1]
    assert (r, info["outcome"], info["reward_case"], info["visible_streak"]) == (-1.0, "lost", "lost", 0)
    assert steps[-1][4]["bounding_box"].tolist() == NO_BOX.tolist() == [-1.0] * 4


def test_lost_after_steps_counts_consecutive_unseen_steps():
    e = TrackingEnv(lost_after_steps=3, success_steps=20, **QUICK)
    try:
        obs, _ = e.reset(seed=0)
        # out of view from step 3 (see above): unseen on steps 3, 4, 5 -> lost on step 5 exactly
        steps = _play(e, [Action.TURN_LEFT] * 20)
        assert [s[3]["target_visible"] for s in steps] == [True, True, False, False, False]
        assert [s[1] for s in steps] == [False] * 4 + [True]
        assert [s[3]["reward_case"] for s in steps[2:]] == ["not_visible", "not_visible", "lost"]
        assert [s[0] for s in steps[2:]] == [-0.9, -0.9, -1.0]
        # seen again in between: the count starts over. L L L (unseen 1) R (seen at 45 deg) L L R: unseen on
        # steps 5, 6, 7 (67.5, 90, 67.5 deg) -> lost on step 7, not on step 6 (3 unseen steps in all)
        e.reset(seed=0)
        steps = _play(e, [3, 3, 3, 2, 3, 3, 2, 2, 2])
        assert [s[3]["target_visible"] for s in steps] == [True, True, False, True, False, False, False]
        assert [s[1] for s in steps] == [False] * 6 + [True] and steps[-1][3]["outcome"] == "lost"
        assert [s[3]["visible_streak"] for s in steps] == [1, 2, 0, 1, 0, 0, 0]
    finally:
        e.close()


def test_success_needs_consecutive_visible_steps():
    e = TrackingEnv(lost_after_steps=3, success_steps=3, **QUICK)
    try:
        e.reset(seed=0)
        # L L L R R R: seen on steps 1, 2, (not 3), 4, 5, 6: the third visible step (4) is not a success,
        # the third consecutive one (6) is
        steps = _play(e, [3, 3, 3, 2, 2, 2, 2])
        assert [s[3]["visible_streak"] for s in steps] == [1, 2, 0, 1, 2, 3]
        assert [s[1] for s in steps] == [False] * 5 + [True]
        r, _, trunc, info, _ = steps[-1]
        assert info["outcome"] == "success" and info["is_success"] and not trunc
        # the success step keeps its own reward (the car, 6 s on, is now small: too far), not a terminal -1
        assert info["reward_case"] == "too_far" and -0.9 <= r < -0.5
    finally:
        e.close()


@pytest.mark.parametrize("max_steps", [100, 6])
def test_following_the_target_succeeds_after_success_steps(max_steps):
    """Success on exactly the 6th visible step; when that is also the last step, success (terminated) wins
    over the time limit (truncated)."""
    from ldvrl_bench.agents.baselines import ServoPolicy

    e = TrackingEnv(success_steps=6, max_steps=max_steps, **QUICK)
    pol = ServoPolicy()
    try:
        obs, _ = e.reset(seed=0)
        for step in range(1, 7):
            obs, r, term, trunc, info = e.step(pol(obs))
            assert (term, trunc, info["visible_streak"]) == (step == 6, False, step)
        assert info["is_success"] and info["outcome"] == "success" and r > -1.0
    finally:
        e.close()


def test_truncated_at_max_steps():
    e = TrackingEnv(max_steps=8, success_steps=8, lost_after_steps=50, **QUICK)
    try:
        e.reset(seed=0)
        for step in range(1, 9):
            _, r, term, trunc, info = e.step(int(Action.TURN_LEFT))
            assert (term, trunc, info["step"]) == (False, step == 8, step)
            assert info["outcome"] == ("truncated" if step == 8 else "running")
        assert r == -0.9 and info["reward_case"] == "not_visible"  # the truncated step keeps its reward
        with pytest.raises(RuntimeError, match="reset"):
            e.step(7)
    finally:
        e.close()


def test_rewards_are_bounded_over_random_play():
    e = TrackingEnv(n_obstacles=20)
    rng = np.random.default_rng(0)
    try:
        e.reset(seed=3)
        ends = set()
        for _ in range(150):
            obs, r, term, trunc, info = e.step(int(rng.integers(8)))
            assert np.all(np.isfinite(obs["depth_frames"]))
            if info["outcome"] in ("collision", "out_of_bounds", "lost"):
                assert term and r == -1.0 and info["reward_case"] in ("collision", "lost")
            else:  # every other step, the terminal success and the truncated one included, is in [-0.9, 1]
                assert -0.9 <= r <= 1.0 and info["reward_case"] not in ("collision", "lost")
                assert (info["reward_case"] == "not_visible") == (not info["target_visible"])
            if term or trunc:
                ends.add(info["outcome"])
                e.reset()
        assert "lost" in ends  # random play loses the target within 150 steps: the terminal branch ran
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


def test_obstacle_jitter_draws_each_count_of_its_range_per_reset_and_keeps_one_world():
    """n_obstacles=4, obstacle_jitter=0.25: 3, 4 or 5 obstacles per episode, in one fixed world seed; the env
    holds one PyBullet world at a time (not one per count), and the same seed gives the same count."""
    e = TrackingEnv(n_obstacles=4, obstacle_jitter=0.25)
    try:
        counts = []
        for seed in range(12):
            e.reset(seed=seed)
            counts.append(len(e.world.obstacles))
            assert len(e._worlds) == 1
        assert set(counts) == {3, 4, 5}
        e.reset(seed=7)
        assert len(e.world.obstacles) == counts[7]
    finally:
        e.close()


def test_without_obstacle_jitter_every_episode_has_n_obstacles_and_the_world_is_reused():
    e = TrackingEnv(n_obstacles=6)
    try:
        e.reset(seed=0)
        first = e.world
        for seed in (1, 2):
            e.reset(seed=seed)
            assert e.world is first and len(e.world.obstacles) == 6
    finally:
        e.close()


def test_non_default_frame_size_and_depth_range_reach_the_observation_and_the_frame_spec():
    e = TrackingEnv(max_depth_m=10.0, frame_width=64, frame_height=36, n_frames=3, **QUICK)
    try:
        obs, info = e.reset(seed=0)
        assert e.frame_spec == FrameSpec(width=64, height=36, n_frames=3, max_depth_m=10.0, input_kind="depth")
        d = obs["depth_frames"]
        assert d.shape == (3, 36, 64) and e.observation_space.contains(obs)
        # level camera, 2 m up: the upper half of the frame is sky, which reads exactly max_depth_m (10, not 20)
        assert d.max() == np.float32(10.0) and np.all(d[:, :18] == np.float32(10.0))
        # the car 8.75 m ahead (within 10 m) is seen, and boxed in the 64 x 36 frame
        x1, y1, x2, y2 = obs["bounding_box"]
        assert info["target_visible"] and 0 <= x1 < 32 < x2 <= 64 and 18 <= y2 <= 36
        assert d[-1, int(y1):int(y2), int(x1):int(x2)].min() < 10.0
    finally:
        e.close()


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
    """Refused at make(), not at the first reset. A small area: the refusal costs the placement's stall (20,000
    failed draws) plus one draw per obstacle placed, so 104 placed here cost ~3 s where the default area's
    ~450 cost ~9 s (shared machine); the message is the same rule (tests/sim/test_geometry.py checks that
    the count it names is exact)."""
    with pytest.raises(ValueError, match=r"^n_obstacles=1000 does not fit: the 40 x 40 m area held 104 obstacles "
                                         r"\(world seed 0, obstacle_clearance_m 1\) before placement stalled; "
                                         r"ask for at most 104$"):
        gym.make(ldvrl_bench.ENV_ID, n_obstacles=1000, area_m=(40.0, 40.0), path_scale=0.3, obstacle_clearance_m=1.0)


@pytest.mark.slow
def test_make_refuses_an_obstacle_jitter_whose_most_does_not_fit():
    """80 +- 50% draws up to 120 where 104 fit: refused at make(), naming the jitter and the count it reaches."""
    with pytest.raises(ValueError, match=r"^n_obstacles=80 with obstacle_jitter=0.5 draws up to 120 per episode, and "
                                         r"n_obstacles=120 does not fit: the 40 x 40 m area held 104 obstacles "):
        gym.make(ldvrl_bench.ENV_ID, n_obstacles=80, obstacle_jitter=0.5, area_m=(40.0, 40.0), path_scale=0.3,
                 obstacle_clearance_m=1.0)
