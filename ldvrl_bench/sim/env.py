"""`TrackingEnv`: the paper's UAV dynamic-object-tracking task behind the Gymnasium API."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ldvrl_bench.sim.config import OBS_MODES, EnvConfig
from ldvrl_bench.sim.path import TargetPath
from ldvrl_bench.sim.reward import compute_reward
from ldvrl_bench.sim.uav import UAVState, integrate
from ldvrl_bench.sim.world import CameraImage, World, plan_obstacles
from ldvrl_runtime.actions import VelocityCommand, validate_action
from ldvrl_runtime.detectors import SegMaskDetector, detection_to_box
from ldvrl_runtime.frames import FrameSpec

RENDER_VIEWS = ("chase", "top")


class TrackingEnv(gym.Env[dict[str, np.ndarray], np.int64]):
    """Follow a moving ground target with a multirotor, seeing only through its front camera.

    ## Description
    The paper's task (Sec. 4.1): a target (a car, or a person) drives a fixed closed path of four legs
    with 8 left and 8 right turns (paper Fig. 5) through an area scattered with obstacles; the UAV must
    keep it in view, centred and at a fair distance, from camera frames alone. The world is built from
    PyBullet primitives drawn by TinyRenderer (``sim/world.py``); the UAV is a velocity-commanded
    multirotor whose velocity and yaw rate follow their set-points with a first-order lag (``sim/uav.py``).

    ## Action Space
    ``Discrete(8)``, paper Table 1: 0 MoveRight, 1 MoveLeft, 2 TurnRight, 3 TurnLeft, 4 MoveUp,
    5 MoveDown, 6 MoveForward, 7 Hover, at the speeds of ``config.speeds`` (default 2 m/s horizontal,
    1 m/s vertical, 45 deg/s yaw). Each action's velocity is commanded for ``action_duration_s`` (0.5 s);
    the next observation's frames are captured during it, ``frame_interval_s`` (0.1 s) apart. An
    integer in [0, 7] (a numpy integer or 0-d integer array too); anything else is a ValueError.

    ## Observation Space
    A ``Dict``; which keys depends on ``obs_mode``:

    - ``depth_frames``: float32 (n, H, W) = (5, 72, 128) by default, planar depth in metres clipped to
      ``max_depth_m``, oldest frame first ("depth", "depth+rgb", "full").
    - ``rgb_frames``: uint8 (n, H, W, 3) ("rgb", "depth+rgb", "full").
    - ``seg_frames``: int32 (n, H, W) PyBullet body ids, -1 for sky; the target's is ``env.target_id``
      ("full").
    - ``bounding_box``: float32 (4,) = (x1, y1, x2, y2), the pixel-edge box of the target in the newest
      frame read off the segmentation mask; all -1 when the target is not visible.

    ## Rewards
    Paper Eq. 8 as read in ``sim/reward.py`` (``reward.variant="ldvrl"``): a collision or leaving the
    area -1; the step the target is lost -1; a centred box (inside the middle half of the width)
    1 / (1 + d / 16 px), d the box centre's distance from the frame centre; a box too close (taller than
    half the frame) or too far (shorter than a tenth) and an off-centre box are penalised in [-0.9, 0).
    Every non-terminal step lies in [-0.9, 1]; ``info["reward_case"]`` names the case.
    ``reward.variant="paper"`` is Eq. 8 printed literally (unbounded; for comparison only).

    ## Starting State
    The target starts at a uniformly drawn point of its path (``random_start``; else at the path's
    first vertex) and drives along it at ``target_speed_mps`` (1.5 m/s, times 1 +- ``speed_jitter``).
    The UAV starts ``start_distance_m`` (8 m) behind the target along the path (the straight-line gap is
    shorter where the path turns between them), ``start_altitude_m`` (2 m) above the ground, at rest and
    yawed to face the target. The first observation is the frames captured while it hovers for one
    action duration, during which the target drives on (0.75 m by default). ``info["collided_at_reset"]``
    flags a start that touches an obstacle. The obstacle layout comes from ``world_seed`` (a new one per
    reset when it is None), the count from ``n_obstacles`` (drawn per reset within ``obstacle_jitter``;
    ``len(env.world.obstacles)``) and, with ``mirror_path``, the path may be mirrored.

    ## Episode End
    Terminated (``info["outcome"]``): "collision" (the UAV touched the ground, an obstacle or the target),
    "out_of_bounds" (it left the area), "lost" (the target out of view for ``lost_after_steps``
    consecutive steps, default 1), or "success" (``info["is_success"]``: in view for ``success_steps``
    = 50 consecutive steps). Truncated ("truncated") after ``max_steps`` (100) steps. The altitude
    ceiling ``max_altitude_m`` is a geofence that holds the UAV, not an end. ``step()`` after an episode
    ended, or after ``close()``, is a RuntimeError until ``reset()`` (which rebuilds a closed world).

    ## Info
    ``outcome``, ``is_success``, ``reward_case``, ``target_visible``, ``visible_streak``, ``step``,
    ``uav_position`` (m), ``uav_yaw`` (rad), ``target_position`` (m), ``target_distance_m``.

    ## Arguments
    Args:
        config: the world and rules; defaults to ``EnvConfig()``.
        obs_mode: "depth" (default), "rgb", "depth+rgb" or "full".
        render_mode: None or "rgb_array" (a chase or top-down view for videos).
        render_view: "chase" (behind and above the UAV) or "top".
        **overrides: EnvConfig fields, so that ``gymnasium.make(ENV_ID, n_obstacles=10)`` works.

    Raises:
        ValueError: a bad argument or config field, or more obstacles than the area holds (the message
            says how many it held; the default area holds 408-480 by world seed, docs/environment.md).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(self, config: EnvConfig | None = None, obs_mode: str = "depth",
                 render_mode: str | None = None, render_view: str = "chase", **overrides: Any) -> None:
        cfg = config or EnvConfig()
        if overrides:
            cfg = cfg.replace(**overrides)
        if obs_mode not in OBS_MODES:
            raise ValueError(f"obs_mode must be one of {OBS_MODES}, got {obs_mode!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if render_view not in RENDER_VIEWS:
            raise ValueError(f"render_view must be one of {RENDER_VIEWS}, got {render_view!r}")
        self.config = cfg
        self.obs_mode = obs_mode
        self.render_mode = render_mode
        self.render_view = render_view
        n, h, w = cfg.n_frames, cfg.frame_height, cfg.frame_width
        self.action_space = spaces.Discrete(8)
        obs: dict[str, spaces.Space[Any]] = {}
        if obs_mode != "rgb":
            obs["depth_frames"] = spaces.Box(0.0, cfg.max_depth_m, (n, h, w), np.float32)
        if obs_mode != "depth":
            obs["rgb_frames"] = spaces.Box(0, 255, (n, h, w, 3), np.uint8)
        if obs_mode == "full":
            obs["seg_frames"] = spaces.Box(-1, np.iinfo(np.int32).max, (n, h, w), np.int32)
        obs["bounding_box"] = spaces.Box(-1.0, np.array([w, h, w, h], np.float32), (4,), np.float32)
        self.observation_space = spaces.Dict(obs)  # type: ignore[assignment]
        self._worlds: dict[tuple[int, bool, int], World] = {}
        self.world: World | None = None
        self.path: TargetPath | None = None
        self._detector: SegMaskDetector | None = None
        n_sub = max(1, round(cfg.action_duration_s / cfg.physics_dt_s))
        self._dt = cfg.action_duration_s / n_sub
        # substep indices after which a frame is captured: the last n_frames, frame_interval_s apart
        self._capture_after = {round((cfg.action_duration_s - (n - 1 - k) * cfg.frame_interval_s) / self._dt) - 1
                               for k in range(n)}
        if len(self._capture_after) != n:
            raise ValueError("EnvConfig: frame_interval_s must be a multiple of physics_dt_s")
        self._uav = UAVState()
        self._target_s = 0.0
        self._target_speed = cfg.target_speed_mps
        self._steps = 0
        self._streak = 0
        self._unseen = 0
        self._done = True
        self.pose_log: list[tuple[np.ndarray, float, float]] | None = None  # camera poses, for benchmarks
        self._closed = False
        # Too many obstacles must fail here, at make(), not at the first reset: plan the layout of the
        # fixed world (of seed 0 when every reset draws a world) once; it costs ~5 ms for 40 obstacles.
        # With obstacle_jitter the most an episode can draw is what must fit.
        most = cfg.obstacle_count_range[1]
        try:
            plan_obstacles(cfg.area_m, TargetPath(scale=cfg.path_scale, mirrored=cfg.mirror_path == "always"),
                           most, cfg.obstacle_clearance_m, cfg.world_seed or 0)
        except ValueError as e:
            if most == cfg.n_obstacles:
                raise
            raise ValueError(f"n_obstacles={cfg.n_obstacles} with obstacle_jitter={cfg.obstacle_jitter:g} draws up to "
                             f"{most} per episode, and {e}") from None

    # -- public properties ----------------------------------------------------------------------------
    @property
    def target_id(self) -> int:
        """Segmentation id of the target in ``seg_frames`` (valid after ``reset``)."""
        if self.world is None:
            raise RuntimeError("call reset() before reading target_id")
        return self.world.target_id

    @property
    def frame_spec(self) -> FrameSpec:
        """Layout of ``depth_frames`` as the networks and the runtime see it."""
        return self.config.frame_spec

    # -- gymnasium API --------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        self._closed = False
        cfg = self.config
        rng = self.np_random
        mirrored = cfg.mirror_path == "always" or (cfg.mirror_path == "random" and bool(rng.integers(2)))
        world_seed = cfg.world_seed if cfg.world_seed is not None else int(rng.integers(2**31 - 1))
        low, high = cfg.obstacle_count_range
        n_obstacles = int(rng.integers(low, high + 1)) if high > low else cfg.n_obstacles  # no draw without jitter
        self.world = self._get_world(world_seed, mirrored, n_obstacles)
        self.path = self.world.path
        self._detector = SegMaskDetector(target_id=self.world.target_id)
        start = float(rng.uniform(0.0, self.path.length)) if cfg.random_start else 0.0
        self._target_s = start + cfg.start_distance_m
        jitter = float(rng.uniform(-cfg.speed_jitter, cfg.speed_jitter)) if cfg.speed_jitter > 0 else 0.0
        self._target_speed = cfg.target_speed_mps * (1.0 + jitter)
        uav_xy = self.path.position(start)
        tgt_xy = self.path.position(self._target_s)
        self._uav = UAVState(position=np.array([uav_xy[0], uav_xy[1], cfg.start_altitude_m]),
                             yaw=math.atan2(tgt_xy[1] - uav_xy[1], tgt_xy[0] - uav_xy[0]))
        self._steps = 0
        self._streak = 0
        self._unseen = 0
        self._done = False
        # the first observation: frames captured while hovering for one action's duration
        images, collided = self._advance(VelocityCommand(0.0, 0.0, 0.0, 0.0))
        obs, box = self._observation(images)
        info = self._info(box is not None, "running", None)
        info["collided_at_reset"] = collided
        return obs, info

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        a = validate_action(action)
        return self.step_command(self.config.speeds.command(a))

    def step_command(self, command: VelocityCommand) -> tuple[dict[str, np.ndarray], float, bool, bool,
                                                             dict[str, Any]]:
        """One step flying any body-frame velocity command (``step`` flies its action's command): what a
        vehicle following free velocity set-points does (``ldvrl-bench sim serve``). Rewards and episode
        ends are the same as ``step``'s.

        Raises:
            ValueError: a command that is not four finite numbers.
        """
        if len(command) != 4 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in command):
            raise ValueError(f"a velocity command is four finite numbers (forward, right, up, yaw_right); "
                             f"got {command!r}")
        command = VelocityCommand(*(float(v) for v in command))
        if self._closed:
            raise RuntimeError("step() called after close(): call reset() first (it rebuilds the world)")
        if self._done:
            raise RuntimeError("step() called with no episode running (before reset() or after the episode "
                               "ended): call reset() first")
        cfg = self.config
        if cfg.speed_change_step and self._steps == cfg.speed_change_step:  # a speed change within the episode
            self._target_speed *= cfg.speed_change_factor
        images, collided = self._advance(command)
        obs, box = self._observation(images)
        self._steps += 1
        visible = box is not None
        self._streak = self._streak + 1 if visible else 0
        self._unseen = 0 if visible else self._unseen + 1
        lost = not collided and self._unseen >= cfg.lost_after_steps
        reward, case = compute_reward(None if box is None else box, collided=collided, lost=lost,
                                      width=cfg.frame_width, height=cfg.frame_height, cfg=cfg.reward)
        success = not collided and not lost and self._streak >= cfg.success_steps
        terminated = collided or lost or success
        truncated = not terminated and self._steps >= cfg.max_steps
        if collided:
            outcome = "out_of_bounds" if self._out_of_bounds() else "collision"
        elif lost:
            outcome = "lost"
        elif success:
            outcome = "success"
        elif truncated:
            outcome = "truncated"
        else:
            outcome = "running"
        self._done = terminated or truncated
        info = self._info(visible, outcome, case)
        return obs, float(reward), terminated, truncated, info

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        if self.render_mode is None:
            return None
        if self.world is None:
            raise RuntimeError("call reset() before render()")
        cfg = self.config
        u = self._uav
        if self.render_view == "chase":
            back = u.forward() * -7.0 + np.array([0.0, 0.0, 3.5])
            eye = u.position + back
            to = u.position - eye
            yaw = math.atan2(to[1], to[0])
            pitch = math.atan2(to[2], math.hypot(to[0], to[1]))
            hfov = 70.0
        else:
            eye = u.position + np.array([0.0, -0.01, 45.0])
            yaw, pitch, hfov = math.pi / 2, math.radians(-89.0), 80.0
        img = self.world.capture(eye, yaw, pitch, cfg.render_width, cfg.render_height, hfov, 0.1, 200.0)
        return img.rgb.copy()

    def close(self) -> None:
        """Release the PyBullet clients; ``reset()`` builds them again."""
        self._release_worlds()
        self._closed = True

    # -- internals ------------------------------------------------------------------------------------
    def _release_worlds(self) -> None:
        for w in self._worlds.values():
            w.close()
        self._worlds.clear()
        self.world = None

    def _get_world(self, world_seed: int, mirrored: bool, n_obstacles: int) -> World:
        key = (world_seed, mirrored, n_obstacles)
        if key not in self._worlds:
            cfg = self.config
            if cfg.world_seed is None or cfg.obstacle_jitter > 0:  # a new world per episode: don't hoard clients
                self._release_worlds()
            path = TargetPath(scale=cfg.path_scale, mirrored=mirrored)
            self._worlds[key] = World(cfg.area_m, path, n_obstacles, cfg.obstacle_clearance_m, world_seed,
                                      cfg.target_kind, cfg.uav_radius_m, cfg.path_overhangs)
        return self._worlds[key]

    def _out_of_bounds(self) -> bool:
        hx, hy = self.config.area_m[0] / 2.0, self.config.area_m[1] / 2.0
        x, y, _ = self._uav.position
        return abs(x) > hx or abs(y) > hy

    def _advance(self, cmd: VelocityCommand) -> tuple[list[CameraImage], bool]:
        """Apply ``cmd`` for one action duration; capture the frames; report a collision.

        After a collision the UAV stays where it hit, so the remaining frames show the crash site.
        """
        assert self.world is not None and self.path is not None
        cfg = self.config
        world = self.world
        u = self._uav
        collided = False
        images: list[CameraImage] = []
        for k in range(round(cfg.action_duration_s / self._dt)):
            self._target_s += self._target_speed * self._dt
            txy, heading = self.path.pose(self._target_s)
            world.set_target_pose(float(txy[0]), float(txy[1]), heading)
            if not collided:
                integrate(u, cmd, self._dt, cfg.velocity_time_constant_s, cfg.yaw_time_constant_s,
                          cfg.max_altitude_m)
                world.set_uav_pose(u.position, u.yaw)
                contacts = world.uav_contacts()
                if contacts or self._out_of_bounds() or u.position[2] < 0.0:
                    collided = True
                    u.velocity[:] = 0.0
                    u.yaw_rate = 0.0
            if k in self._capture_after:
                eye = u.position + u.forward() * (cfg.uav_radius_m + 0.05)
                pitch = math.radians(cfg.camera_pitch_deg)
                if self.pose_log is not None:
                    self.pose_log.append((eye.copy(), u.yaw, pitch))
                images.append(world.capture(eye, u.yaw, pitch, cfg.frame_width, cfg.frame_height, cfg.fov_deg,
                                            cfg.near_plane_m, cfg.max_depth_m))
        return images, collided

    def _observation(self, images: list[CameraImage]) -> tuple[dict[str, np.ndarray], np.ndarray | None]:
        assert self._detector is not None
        det = self._detector.detect(images[-1].seg)
        box = detection_to_box(det)
        obs: dict[str, np.ndarray] = {}
        if self.obs_mode != "rgb":
            # finite by construction: the z-buffer is in [0, 1] and capture() clips to max_depth_m
            obs["depth_frames"] = np.stack([im.depth_m for im in images])
        if self.obs_mode != "depth":
            obs["rgb_frames"] = np.stack([im.rgb for im in images])
        if self.obs_mode == "full":
            obs["seg_frames"] = np.stack([im.seg for im in images])
        obs["bounding_box"] = box
        return obs, (None if det is None else box)

    def _info(self, visible: bool, outcome: str, case: str | None) -> dict[str, Any]:
        assert self.path is not None
        u = self._uav
        txy = self.path.position(self._target_s)
        return {
            "outcome": outcome,
            "is_success": outcome == "success",
            "reward_case": case,
            "target_visible": visible,
            "visible_streak": self._streak,
            "step": self._steps,
            "uav_position": u.position.copy(),
            "uav_yaw": u.yaw,
            "target_position": np.array([txy[0], txy[1], 0.0]),
            "target_distance_m": float(math.hypot(u.position[0] - txy[0], u.position[1] - txy[1])),
        }

