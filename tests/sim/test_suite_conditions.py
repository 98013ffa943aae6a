"""What the suite's new env conditions need: beams across the path, and a speed change within an episode."""

import numpy as np
import pytest

from ldvrl_bench.sim import EnvConfig
from ldvrl_bench.sim.env import TrackingEnv
from ldvrl_bench.sim.path import TargetPath
from ldvrl_bench.sim.world import OVERHANG_BOTTOM_M, OVERHANG_THICKNESS_M, World, plan_overhangs
from ldvrl_runtime.actions import Action


def test_overhangs_lie_across_the_path_at_the_stated_heights():
    path = TargetPath()
    beams = plan_overhangs(path, 30, seed=4)
    assert len(beams) == 30 and plan_overhangs(path, 30, seed=4) == beams
    for b in beams:
        assert path.distance_to(np.array([b.x, b.y])) < 1e-6
        assert OVERHANG_BOTTOM_M[0] <= b.bottom <= OVERHANG_BOTTOM_M[1]
    assert plan_overhangs(path, 0, seed=4) == []


def test_a_uav_in_a_beam_touches_it_and_one_under_it_does_not():
    w = World((115.0, 100.0), TargetPath(), 0, 3.0, seed=2, overhangs=1)
    try:
        b = plan_overhangs(w.path, 1, seed=2)[0]
        (beam_id,) = w.overhang_ids
        w.set_uav_pose(np.array([b.x, b.y, b.bottom + OVERHANG_THICKNESS_M / 2]), 0.0)
        assert beam_id in w.uav_contacts()
        w.set_uav_pose(np.array([b.x, b.y, b.bottom - 0.5]), 0.0)  # 0.15 m below it (radius 0.35)
        assert beam_id not in w.uav_contacts()
    finally:
        w.close()


def test_no_overhangs_by_default_leaves_the_obstacles_as_they_were():
    a = World((115.0, 100.0), TargetPath(), 10, 3.0, seed=0)
    b = World((115.0, 100.0), TargetPath(), 10, 3.0, seed=0, overhangs=5)
    try:
        assert a.overhang_ids == [] and len(b.overhang_ids) == 5
        assert [(o.x, o.y, o.radius) for o in a.obstacles] == [(o.x, o.y, o.radius) for o in b.obstacles]
    finally:
        a.close()
        b.close()
    assert EnvConfig().path_overhangs == 0 and EnvConfig().speed_change_step == 0


def test_the_target_speed_changes_after_the_stated_step():
    env = TrackingEnv(EnvConfig(n_obstacles=0, random_start=False, target_speed_mps=1.0, speed_change_step=2,
                                speed_change_factor=2.0))
    try:
        _, info = env.reset(seed=1)
        pos = [info["target_position"]]
        for _ in range(4):  # on the first 50 m leg throughout: straight-line steps are arc lengths
            pos.append(env.step(int(Action.HOVER))[4]["target_position"])
        moved = [float(np.linalg.norm(b - a)) for a, b in zip(pos, pos[1:], strict=False)]
        assert moved == pytest.approx([0.5, 0.5, 1.0, 1.0])  # 0.5 s steps at 1 m/s, then at 2 m/s
        _, info = env.reset(seed=1)  # a new episode starts at the configured speed again
        p0 = info["target_position"]
        assert float(np.linalg.norm(env.step(int(Action.HOVER))[4]["target_position"] - p0)) == pytest.approx(0.5)
    finally:
        env.close()


def test_speed_change_fields_are_checked():
    with pytest.raises(ValueError, match="speed_change_factor"):
        EnvConfig(speed_change_factor=0.0)
    with pytest.raises(ValueError, match="speed_change_step"):
        EnvConfig(speed_change_step=-1)
    with pytest.raises(ValueError, match="path_overhangs"):
        EnvConfig(path_overhangs=-2)
