import math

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
        assert len({o.kind for o in w.obstacles}) >= 3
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
