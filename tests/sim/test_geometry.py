import math
import re

import numpy as np
import pybullet as p
import pytest

from ldvrl_bench.sim.path import TargetPath
from ldvrl_bench.sim.world import World, linearize_depth, vertical_fov_deg


def test_linearize_depth_inverts_the_projection():
    near, far = 0.1, 21.0
    for z in (0.5, 3.0, 10.0, 20.0):
        # OpenGL perspective depth of a point at planar distance z, mapped to [0, 1]
        ndc = (far + near) / (far - near) - 2 * far * near / ((far - near) * z)
        zbuf = (ndc + 1) / 2
        assert linearize_depth(np.array([zbuf]), near, far)[0] == pytest.approx(z, rel=1e-4)


def test_vertical_fov_of_a_90_degree_128x72_camera():
    assert vertical_fov_deg(90.0, 128, 72) == pytest.approx(2 * math.degrees(math.atan(72 / 128)))


@pytest.fixture(scope="module")
def empty_world():
    w = World((60.0, 60.0), TargetPath(scale=0.3), n_obstacles=0, clearance=1.0, seed=0)
    yield w
    w.close()


@pytest.mark.parametrize("distance", [2.0, 5.0, 12.0])
def test_rendered_depth_matches_a_wall_at_known_distance(empty_world, distance):
    c = empty_world.client
    half = [0.1, 5.0, 5.0]
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
    eye = np.array([0.0, 0.0, 3.0])
    wall = p.createMultiBody(0, col, vis, [distance + 0.1, 0.0, 3.0], physicsClientId=c)
    empty_world.set_target_pose(-20.0, -20.0, 0.0)
    try:
        img = empty_world.capture(eye, 0.0, 0.0, 128, 72, 90.0, 0.1, 20.0)
        # planar depth is the same across the wall's face: check the centre and an off-axis pixel
        assert img.depth_m[36, 64] == pytest.approx(distance, rel=0.02)
        assert img.depth_m[36, 80] == pytest.approx(distance, rel=0.02)
        assert img.seg[36, 64] == wall
        assert img.depth_m.max() <= 20.0
    finally:
        p.removeBody(wall, physicsClientId=c)


def test_sky_reads_as_max_range(empty_world):
    img = empty_world.capture(np.array([0.0, 0.0, 3.0]), 0.0, math.radians(60), 128, 72, 90.0, 0.1, 20.0)
    assert img.depth_m[0, 64] == pytest.approx(20.0)
    assert img.seg[0, 64] == -1


def test_obstacles_never_on_the_path():
    path = TargetPath()
    w = World((115.0, 100.0), path, n_obstacles=40, clearance=3.0, seed=7)
    try:
        assert len(w.obstacles) == 40
        kinds = [o.kind for o in w.obstacles]  # the kinds cycle box, cylinder, sphere, tree: 10 of each in 40
        assert {k: kinds.count(k) for k in set(kinds)} == {"box": 10, "cylinder": 10, "sphere": 10, "tree": 10}
        for o in w.obstacles:
            assert path.distance_to(np.array([o.x, o.y])) >= o.radius + 3.0 - 1e-9
    finally:
        w.close()


def test_same_world_seed_same_layout():
    a = World((115.0, 100.0), TargetPath(), 20, 3.0, seed=3)
    b = World((115.0, 100.0), TargetPath(), 20, 3.0, seed=3)
    try:
        assert [(o.kind, o.x, o.y, o.radius) for o in a.obstacles] == [(o.kind, o.x, o.y, o.radius)
                                                                    for o in b.obstacles]
    finally:
        a.close()
        b.close()


def test_view_matrix_of_a_level_camera_looking_along_x():
    from ldvrl_bench.sim.world import view_matrix

    w = World((60.0, 60.0), TargetPath(scale=0.3), n_obstacles=0, clearance=1.0, seed=0)
    try:
        eye = np.array([1.0, 2.0, 3.0])
        # OpenGL look-at by hand, column-major as PyBullet returns it. Looking along f = +x with up +z:
        # side s = f x up = (0, -1, 0), u = s x f = (0, 0, 1); rows [s | -s.eye], [u | -u.eye], [-f | f.eye]
        # = [0 -1 0 2], [0 0 1 -3], [-1 0 0 1]
        got = view_matrix(eye, 0.0, 0.0, w.client)
        assert got == pytest.approx([0, 0, -1, 0, -1, 0, 0, 0, 0, 1, 0, 0, 2, -3, 1, 1], abs=1e-9)
        # yaw 90 deg, pitch -90 deg: f = (0, 0, -1), up = (0, 1, 0) -> s = (1, 0, 0), u = (0, 1, 0):
        # rows [1 0 0 -1], [0 1 0 -2], [0 0 1 -3]: straight down, the image's up along +y
        down = view_matrix(eye, math.pi / 2, -math.pi / 2, w.client)
        assert down == pytest.approx([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, -1, -2, -3, 1], abs=1e-9)
        # a point 5 m ahead of the level camera lands on its optical axis at camera z = -5
        m = np.array(got).reshape(4, 4).T
        assert m @ np.array([6.0, 2.0, 3.0, 1.0]) == pytest.approx([0, 0, -5, 1], abs=1e-9)
    finally:
        w.close()


def test_obstacle_footprints_never_overlap_at_high_density():
    """The neighbour grid must find every conflict: no two footprints closer than the gap."""
    from ldvrl_bench.sim.world import OBSTACLE_GAP_M, plan_obstacles

    specs = plan_obstacles((115.0, 100.0), TargetPath(), 300, 3.0, seed=2)
    assert len(specs) == 300
    xy = np.array([(o.x, o.y) for o in specs])
    r = np.array([o.radius for o in specs])
    d = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
    need = r[:, None] + r[None, :] + OBSTACLE_GAP_M
    np.fill_diagonal(d, np.inf)
    assert (d >= need).all()
    assert [o.kind for o in specs[:5]] == ["box", "cylinder", "sphere", "tree", "box"]


def test_world_bodies_are_the_planned_obstacles():
    from ldvrl_bench.sim.world import plan_obstacles

    path = TargetPath(mirrored=True)
    w = World((115.0, 100.0), path, 12, 3.0, seed=5)
    try:
        plan = plan_obstacles((115.0, 100.0), path, 12, 3.0, seed=5)
        assert [(o.kind, o.x, o.y, o.radius, o.height) for o in w.obstacles] == [
            (o.kind, o.x, o.y, o.radius, o.height) for o in plan]
        pos, _ = p.getBasePositionAndOrientation(w.obstacles[0].body_id, physicsClientId=w.client)
        assert pos[:2] == pytest.approx((plan[0].x, plan[0].y))
        assert plan[0].half is not None and pos[2] == pytest.approx(plan[0].half[2])  # a box stands on the ground
    finally:
        w.close()


def test_more_obstacles_than_the_area_holds_is_refused_with_the_count_it_held():
    from ldvrl_bench.sim.world import plan_obstacles

    area, path = (40.0, 40.0), TargetPath(scale=0.3)
    with pytest.raises(ValueError) as e:
        plan_obstacles(area, path, 1000, 1.0, seed=0)
    msg = str(e.value)
    m = re.fullmatch(r"n_obstacles=1000 does not fit: the 40 x 40 m area held (\d+) obstacles \(world seed 0, "
                     r"obstacle_clearance_m 1\) before placement stalled; ask for at most (\d+)", msg)
    assert m is not None, msg
    held = int(m.group(1))
    assert int(m.group(2)) == held and 10 < held < 1000
    # "at most held" is true: that many fit, and they are the same obstacles
    assert len(plan_obstacles(area, path, held, 1.0, seed=0)) == held
