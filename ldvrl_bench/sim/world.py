"""The PyBullet world: ground, obstacles, target and UAV bodies built from primitives, and the camera.

Everything is built from primitive shapes (no meshes) and drawn by PyBullet's TinyRenderer with
shadows off: at 128x72 a frame costs ~1.5-2 ms here, and mesh robots would cost 5-20 ms each.
Each World owns its own PyBullet client (``p.DIRECT``), so several envs can live in one process.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ldvrl_bench.sim.path import TargetPath
from ldvrl_bench.sim.quiet_pybullet import pybullet as p

OBSTACLE_KINDS = ("box", "cylinder", "sphere", "tree")


@dataclass(frozen=True)
class ObstacleSpec:
    """Where and what one obstacle is, before it becomes a PyBullet body (see ``plan_obstacles``).

    ``half`` is the box's half-extents (boxes only); ``shade`` scales its colour.
    """

    kind: str
    x: float
    y: float
    radius: float
    height: float
    yaw: float
    shade: float
    half: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class Obstacle:
    """One obstacle: kind, centre (x, y), footprint radius and height (for maps and placement)."""

    kind: str
    x: float
    y: float
    radius: float
    height: float
    body_id: int


# The largest footprint radius an obstacle can draw (a 3 x 3 m half-extent box) and the gap kept between
# footprints: together they bound how far apart two obstacles can be and still conflict.
MAX_OBSTACLE_RADIUS_M = math.hypot(3.0, 3.0)
OBSTACLE_GAP_M = 0.5
# Placement gives up after this many draws in a row that fit nowhere, whatever ``n`` is: so a request
# that fails placed exactly the obstacles that fit (any smaller ``n`` gets the same first ones), and
# finding out costs seconds, not minutes. Measured on the default area (docs/environment.md): 408-480
# fit by world seed (0-19), and no count that the earlier rule (give up after 200 n draws) placed whole
# is refused (world seeds 0-9): every layout it built is built again, draw for draw.
MAX_FAILED_DRAWS_IN_A_ROW = 20_000


def plan_obstacles(area_m: tuple[float, float], path: TargetPath, n: int, clearance: float,
                   seed: int) -> list[ObstacleSpec]:
    """Scatter ``n`` obstacles over the area from ``seed``, keeping ``clearance`` to the path.

    Kinds cycle box, cylinder, sphere, tree; every other obstacle is drawn near the path (where the
    UAV has to fly around it), the rest anywhere. A draw that overlaps the path's clearance, the area's
    edge or another obstacle (footprints plus ``OBSTACLE_GAP_M``) is redrawn. Neighbours are looked up in
    a grid of cells one conflict distance wide, so each draw costs the same however many are placed.

    Raises:
        ValueError: the area cannot hold ``n`` obstacles: the message says how many it held.
    """
    rng = np.random.default_rng(seed)
    hx, hy = area_m[0] / 2.0, area_m[1] / 2.0
    cell = 2 * MAX_OBSTACLE_RADIUS_M + OBSTACLE_GAP_M
    grid: dict[tuple[int, int], list[ObstacleSpec]] = {}
    placed: list[ObstacleSpec] = []
    failed_in_a_row = 0
    while len(placed) < n and failed_in_a_row < MAX_FAILED_DRAWS_IN_A_ROW:
        failed_in_a_row += 1
        kind = OBSTACLE_KINDS[len(placed) % len(OBSTACLE_KINDS)]
        half: tuple[float, float, float] | None = None
        if kind == "box":
            hb = rng.uniform([0.5, 0.5, 1.0], [3.0, 3.0, 4.0])
            half = (float(hb[0]), float(hb[1]), float(hb[2]))
            radius = float(np.hypot(hb[0], hb[1]))
            height = 2 * half[2]
        elif kind == "cylinder":
            radius = float(rng.uniform(0.3, 1.5))
            height = float(rng.uniform(2.0, 8.0))
        elif kind == "sphere":
            radius = float(rng.uniform(0.6, 2.0))
            height = 2 * radius
        else:  # tree: trunk cylinder + sphere crown
            radius = float(rng.uniform(1.0, 2.2))
            height = float(rng.uniform(3.5, 7.0))
        if len(placed) % 2 == 0:  # half lie near the path, where the UAV has to fly around them
            s = float(rng.uniform(0.0, path.length))
            base, heading = path.pose(s)
            side = float(rng.choice([-1.0, 1.0])) * (radius + clearance + float(rng.uniform(0.2, 5.0)))
            x = float(base[0] - side * math.sin(heading))
            y = float(base[1] + side * math.cos(heading))
            if abs(x) > hx - radius or abs(y) > hy - radius:
                continue
        else:
            x = float(rng.uniform(-hx + radius, hx - radius))
            y = float(rng.uniform(-hy + radius, hy - radius))
        # the cheap neighbour test first: near capacity it is the one that fails (the order changes no layout)
        ci, cj = math.floor(x / cell), math.floor(y / cell)
        near = (o for di in (-1, 0, 1) for dj in (-1, 0, 1) for o in grid.get((ci + di, cj + dj), ()))
        if any(math.hypot(x - o.x, y - o.y) < radius + o.radius + OBSTACLE_GAP_M for o in near):
            continue
        if path.distance_to(np.array([x, y])) < radius + clearance:
            continue
        yaw = float(rng.uniform(0, math.pi))
        shade = float(rng.uniform(0.75, 1.15))
        spec = ObstacleSpec(kind, x, y, radius, height, yaw, shade, half)
        placed.append(spec)
        grid.setdefault((ci, cj), []).append(spec)
        failed_in_a_row = 0
    if len(placed) < n:
        raise ValueError(f"n_obstacles={n} does not fit: the {area_m[0]:g} x {area_m[1]:g} m area held "
                         f"{len(placed)} obstacles (world seed {seed}, obstacle_clearance_m {clearance:g}) "
                         f"before placement stalled; ask for at most {len(placed)}")
    return placed


#: Beams across the path: bottom height range (m) above the ground (the vehicle is 1.35 m tall, the person
#: 1.8 m: both pass under), thickness and length (m; the default 3 m clearance on each side of the path).
OVERHANG_BOTTOM_M = (1.9, 3.2)
OVERHANG_THICKNESS_M = 0.4
OVERHANG_LENGTH_M = 6.0


@dataclass(frozen=True)
class OverhangSpec:
    """A beam laid across the path: centre (x, y) on the path, the path's heading there, bottom height."""

    x: float
    y: float
    heading: float
    bottom: float


def plan_overhangs(path: TargetPath, n: int, seed: int) -> list[OverhangSpec]:
    """``n`` beams across the path at arc positions drawn uniformly from ``seed`` (their own stream).

    Why overhangs: obstacles are otherwise kept ``obstacle_clearance_m`` off the path and the UAV starts
    on it, so a UAV that just follows the target never has to avoid anything. A beam above the target's
    roof and near the UAV's start altitude (2 m) is on the path for the UAV only (low branches, gantries,
    footbridges). Drawn from a stream of their own, so adding them moves no other obstacle.
    """
    rng = np.random.default_rng([seed, 0x0E7A])
    out = []
    for _ in range(n):
        s = float(rng.uniform(0.0, path.length))
        base, heading = path.pose(s)
        out.append(OverhangSpec(float(base[0]), float(base[1]), float(heading),
                                float(rng.uniform(*OVERHANG_BOTTOM_M))))
    return out


@dataclass
class CameraImage:
    """One capture: RGB uint8 (H, W, 3), planar depth in metres float32 (H, W), segmentation int32 (H, W)."""

    rgb: np.ndarray
    depth_m: np.ndarray
    seg: np.ndarray


GL_FAR_FACTOR = 1.05  # OpenGL far plane / depth clip range (see World.projection_matrix)


def linearize_depth(zbuffer: np.ndarray, near: float, far: float) -> np.ndarray:
    """OpenGL z-buffer values in [0, 1] -> planar depth in metres (distance along the optical axis)."""
    z = np.asarray(zbuffer, dtype=np.float32)
    return (far * near) / (far - (far - near) * z)


def vertical_fov_deg(horizontal_fov_deg: float, width: int, height: int) -> float:
    """Vertical FOV of a camera with square pixels and the given horizontal FOV."""
    return math.degrees(2.0 * math.atan(math.tan(math.radians(horizontal_fov_deg) / 2.0) * height / width))


def view_matrix(eye: np.ndarray, yaw: float, pitch: float, client: int) -> list[float]:
    """OpenGL view matrix of a camera at ``eye`` looking along (yaw, pitch) in radians, with no roll."""
    cp, sp, cy, sy = math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    fwd = np.array([cp * cy, cp * sy, sp])
    up = np.array([-sp * cy, -sp * sy, cp])
    return list(p.computeViewMatrix(eye.tolist(), (eye + fwd).tolist(), up.tolist(), physicsClientId=client))


class World:
    """The tracking world of one episode layout.

    Args:
        area_m: (x, y) size of the area, centred on the origin.
        path: the target's path (obstacles never come within ``clearance`` of it).
        n_obstacles: how many obstacles to scatter.
        clearance: gap between an obstacle's footprint and the path, metres.
        seed: seed of the obstacle layout and colours.
        target_kind: "vehicle" or "person".
        uav_radius: UAV collision sphere radius.
        overhangs: beams across the path (``plan_overhangs``); 0 adds none.
    """

    def __init__(self, area_m: tuple[float, float], path: TargetPath, n_obstacles: int, clearance: float,
                 seed: int, target_kind: str = "vehicle", uav_radius: float = 0.35, overhangs: int = 0) -> None:
        self.area_m = area_m
        self.path = path
        self.client = p.connect(p.DIRECT)
        c = self.client
        self._proj_cache: dict[tuple[int, int, float, float, float], list[float]] = {}
        p.configureDebugVisualizer(p.COV_ENABLE_SHADOWS, 0, physicsClientId=c)
        p.setGravity(0, 0, 0, physicsClientId=c)  # motion is kinematic: bodies are posed, never simulated
        hx, hy = area_m[0] / 2.0, area_m[1] / 2.0
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[hx + 20, hy + 20, 0.05], physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[hx + 20, hy + 20, 0.05],
                                  rgbaColor=[0.42, 0.47, 0.40, 1.0], physicsClientId=c)
        self.ground_id = p.createMultiBody(0, col, vis, [0, 0, -0.05], physicsClientId=c)
        self.obstacles = [self._make_obstacle(o) for o in plan_obstacles(area_m, path, n_obstacles, clearance, seed)]
        self.overhang_ids = [self._make_overhang(o) for o in plan_overhangs(path, overhangs, seed)]
        self.target_id, self.target_height = self._make_target(target_kind)
        ucol = p.createCollisionShape(p.GEOM_SPHERE, radius=uav_radius, physicsClientId=c)
        uvis = p.createVisualShapeArray(
            shapeTypes=[p.GEOM_BOX, p.GEOM_BOX, p.GEOM_BOX],
            halfExtents=[[0.3, 0.04, 0.03], [0.04, 0.3, 0.03], [0.1, 0.08, 0.06]],
            rgbaColors=[[0.1, 0.1, 0.1, 1], [0.1, 0.1, 0.1, 1], [0.9, 0.6, 0.1, 1]],
            visualFramePositions=[[0, 0, 0], [0, 0, 0], [0, 0, 0.03]], physicsClientId=c)
        # mass > 0 so that Bullet reports its contacts against static bodies (static-static pairs are
        # never tested); gravity is off and the simulation never steps, so it does not fall.
        self.uav_id = p.createMultiBody(1.0, ucol, uvis, [0, 0, 2], physicsClientId=c)
        self.uav_radius = uav_radius

    # -- construction ---------------------------------------------------------------------------------
    def _make_obstacle(self, spec: ObstacleSpec) -> Obstacle:
        c = self.client
        kind, x, y, radius, height, shade, half = (spec.kind, spec.x, spec.y, spec.radius, spec.height, spec.shade,
                                                   spec.half)

        def rgba(r: float, g: float, b: float) -> list[float]:
            return [min(1.0, r * shade), min(1.0, g * shade), min(1.0, b * shade), 1.0]

        orn = p.getQuaternionFromEuler([0, 0, spec.yaw])
        if kind == "box":
            assert half is not None
            col = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(half), physicsClientId=c)
            vis = p.createVisualShape(p.GEOM_BOX, halfExtents=list(half), rgbaColor=rgba(0.6, 0.6, 0.62),
                                      physicsClientId=c)
            pos = [x, y, float(half[2])]
        elif kind == "cylinder":
            col = p.createCollisionShape(p.GEOM_CYLINDER, radius=radius, height=height, physicsClientId=c)
            vis = p.createVisualShape(p.GEOM_CYLINDER, radius=radius, length=height,
                                      rgbaColor=rgba(0.55, 0.45, 0.35), physicsClientId=c)
            pos = [x, y, height / 2]
        elif kind == "sphere":
            col = p.createCollisionShape(p.GEOM_SPHERE, radius=radius, physicsClientId=c)
            vis = p.createVisualShape(p.GEOM_SPHERE, radius=radius, rgbaColor=rgba(0.5, 0.52, 0.6),
                                      physicsClientId=c)
            pos = [x, y, radius]
        else:
            trunk_h = height - radius
            col = p.createCollisionShapeArray(
                shapeTypes=[p.GEOM_CYLINDER, p.GEOM_SPHERE], radii=[0.25, radius], lengths=[trunk_h, 0],
                collisionFramePositions=[[0, 0, trunk_h / 2], [0, 0, trunk_h]], physicsClientId=c)
            vis = p.createVisualShapeArray(
                shapeTypes=[p.GEOM_CYLINDER, p.GEOM_SPHERE], radii=[0.25, radius], lengths=[trunk_h, 0],
                rgbaColors=[rgba(0.45, 0.3, 0.15), rgba(0.2, 0.5, 0.2)],
                visualFramePositions=[[0, 0, trunk_h / 2], [0, 0, trunk_h]], physicsClientId=c)
            pos = [x, y, 0.0]
        body = p.createMultiBody(0, col, vis, pos, orn, physicsClientId=c)
        return Obstacle(kind, x, y, radius, height, body)

    def _make_overhang(self, spec: OverhangSpec) -> int:
        c = self.client
        half = [OVERHANG_THICKNESS_M / 2, OVERHANG_LENGTH_M / 2, OVERHANG_THICKNESS_M / 2]
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=[0.4, 0.28, 0.16, 1.0], physicsClientId=c)
        orn = p.getQuaternionFromEuler([0, 0, spec.heading])  # the beam's long (y) axis lies across the path
        pos = [spec.x, spec.y, spec.bottom + OVERHANG_THICKNESS_M / 2]
        return int(p.createMultiBody(0, col, vis, pos, orn, physicsClientId=c))

    def _make_target(self, kind: str) -> tuple[int, float]:
        c = self.client
        if kind == "vehicle":
            types = [p.GEOM_BOX, p.GEOM_BOX]
            halves = [[1.1, 0.55, 0.3], [0.6, 0.5, 0.25]]
            frames = [[0, 0, 0.55], [-0.1, 0, 1.1]]
            colors = [[0.85, 0.12, 0.1, 1], [0.2, 0.25, 0.8, 1]]
            col = p.createCollisionShapeArray(shapeTypes=types, halfExtents=halves,
                                              collisionFramePositions=frames, physicsClientId=c)
            vis = p.createVisualShapeArray(shapeTypes=types, halfExtents=halves, rgbaColors=colors,
                                           visualFramePositions=frames, physicsClientId=c)
            height = 1.35
        else:
            types = [p.GEOM_CYLINDER, p.GEOM_SPHERE]
            col = p.createCollisionShapeArray(shapeTypes=types, radii=[0.25, 0.14], lengths=[1.5, 0],
                                              collisionFramePositions=[[0, 0, 0.75], [0, 0, 1.66]],
                                              physicsClientId=c)
            vis = p.createVisualShapeArray(shapeTypes=types, radii=[0.25, 0.14], lengths=[1.5, 0],
                                           rgbaColors=[[0.85, 0.12, 0.1, 1], [0.95, 0.8, 0.65, 1]],
                                           visualFramePositions=[[0, 0, 0.75], [0, 0, 1.66]], physicsClientId=c)
            height = 1.8
        return p.createMultiBody(0, col, vis, [0, 0, 0], physicsClientId=c), height

    # -- state ----------------------------------------------------------------------------------------
    def set_target_pose(self, x: float, y: float, yaw: float) -> None:
        p.resetBasePositionAndOrientation(self.target_id, [x, y, 0.0], p.getQuaternionFromEuler([0, 0, yaw]),
                                          physicsClientId=self.client)

    def set_uav_pose(self, pos: np.ndarray, yaw: float) -> None:
        p.resetBasePositionAndOrientation(self.uav_id, [float(v) for v in pos],
                                          p.getQuaternionFromEuler([0, 0, yaw]), physicsClientId=self.client)

    def uav_contacts(self) -> set[int]:
        """Ids of the bodies the UAV touches now (ground, obstacles, target)."""
        p.performCollisionDetection(physicsClientId=self.client)
        return {int(cp[2]) for cp in p.getContactPoints(bodyA=self.uav_id, physicsClientId=self.client)}

    # -- camera ---------------------------------------------------------------------------------------
    def projection_matrix(self, width: int, height: int, hfov_deg: float, near: float, far: float) -> list[float]:
        """Projection of a ``width`` x ``height`` camera with horizontal FOV ``hfov_deg`` (cached).

        The z-buffer's far plane sits ``GL_FAR_FACTOR`` past the clip range ``far`` so that "at max
        range" stays resolvable.
        """
        key = (width, height, hfov_deg, near, far)
        proj = self._proj_cache.get(key)
        if proj is None:
            proj = list(p.computeProjectionMatrixFOV(vertical_fov_deg(hfov_deg, width, height), width / height,
                                                     near, far * GL_FAR_FACTOR, physicsClientId=self.client))
            self._proj_cache[key] = proj
        return proj

    def capture(self, eye: np.ndarray, yaw: float, pitch: float, width: int, height: int, hfov_deg: float,
                near: float, far: float) -> CameraImage:
        """Render one frame from a camera at ``eye`` looking along (yaw, pitch), in radians.

        Returns planar depth clipped to ``far``; sky and anything beyond read as ``far``.
        """
        view = view_matrix(eye, yaw, pitch, self.client)
        proj = self.projection_matrix(width, height, hfov_deg, near, far)
        gl_far = far * GL_FAR_FACTOR
        _, _, rgba, zbuf, seg = p.getCameraImage(width, height, view, proj, shadow=0,
                                                 renderer=p.ER_TINY_RENDERER, physicsClientId=self.client)
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)
        depth = linearize_depth(np.asarray(zbuf).reshape(height, width), near, gl_far)
        np.minimum(depth, np.float32(far), out=depth)
        seg = np.asarray(seg, dtype=np.int32).reshape(height, width)
        return CameraImage(rgb=rgba[..., :3], depth_m=depth, seg=seg)

    def close(self) -> None:
        if self.client is not None and self.client >= 0:
            try:
                p.disconnect(physicsClientId=self.client)
            except p.error:  # already disconnected
                pass
            self.client = -1
