"""Configuration of the tracking world and environment, validated at construction."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from ldvrl_runtime.actions import ActionSpeeds
from ldvrl_runtime.configs import check_value, config_from_dict, config_to_dict
from ldvrl_runtime.frames import DEFAULT_MAX_DEPTH_M, FRAME_HEIGHT, FRAME_WIDTH, N_FRAMES, FrameSpec

TARGET_KINDS = ("vehicle", "person")
REWARD_VARIANTS = ("ldvrl", "paper", "paper-normalised")
OBS_MODES = ("depth", "rgb", "depth+rgb", "full")


@dataclass(frozen=True)
class RewardConfig:
    """Thresholds and shaping of the reward (paper Eq. 8; our reading is in docs/paper-notes.md).

    Attributes:
        variant: "ldvrl" (bounded, case-prioritised reading, default), "paper" (Eq. 8 literally:
            first matching case in printed order, distance in pixels; unbounded, kept for comparison) or
            "paper-normalised" (our case order, with Eq. 8's own shapes 1/d and -d on the distance
            normalised by the frame's half-diagonal, scaled to [-1, 1]; see sim/reward.py).
        center_band_fraction: width fraction of the central band that earns positive reward (paper 0.5:
            x1 > 32 and x2 < 96 on a 128-px frame; Table 2 sweeps 0.25-0.60).
        too_close_height_fraction: box height above this fraction of the frame height is "too close"
            (paper 0.5 = 36 px).
        too_far_height_fraction: box height below this fraction is "too far" (paper 0.1 = 7.2 px).
        center_distance_scale_px: d0 of the centred reward 1 / (1 + d / d0).
        normalised_distance_floor: "paper-normalised" only: the centred reward is
            min(1, floor / d_n), i.e. 1/d scaled so that it reaches 1 at d_n = floor (d_n = d / half-diagonal).
        penalty_floor: no non-terminal step is worse than this (collision and loss: -1 by default).
        collision_reward: reward of a collision / leaving the area (-1; any finite value <= penalty_floor:
            below -1 makes ending an episode cost more than a few bad steps).
        lost_reward: reward of the step on which the target is lost (-1; the same range).
    """

    variant: str = "ldvrl"
    center_band_fraction: float = 0.5
    too_close_height_fraction: float = 0.5
    too_far_height_fraction: float = 0.1
    center_distance_scale_px: float = 16.0
    normalised_distance_floor: float = 0.05
    penalty_floor: float = -0.9
    collision_reward: float = -1.0
    lost_reward: float = -1.0

    def __post_init__(self) -> None:
        if self.variant not in REWARD_VARIANTS:
            raise ValueError(f"RewardConfig.variant must be one of {REWARD_VARIANTS}, got {self.variant!r}")
        for name in ("center_band_fraction", "too_close_height_fraction", "too_far_height_fraction"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 < v < 1.0):
                raise ValueError(f"RewardConfig.{name} must be in (0, 1), got {v!r}")
        if self.too_far_height_fraction >= self.too_close_height_fraction:
            raise ValueError("RewardConfig.too_far_height_fraction must be below too_close_height_fraction")
        if not self.center_distance_scale_px > 0:
            raise ValueError(f"RewardConfig.center_distance_scale_px must be > 0, "
                             f"got {self.center_distance_scale_px!r}")
        if not 0.0 < self.normalised_distance_floor <= 1.0:
            raise ValueError(f"RewardConfig.normalised_distance_floor must be in (0, 1], "
                             f"got {self.normalised_distance_floor!r}")
        if not -1.0 < self.penalty_floor < 0.0:
            raise ValueError(f"RewardConfig.penalty_floor must be in (-1, 0), got {self.penalty_floor!r}")
        for name in ("collision_reward", "lost_reward"):
            # at most the floor, so that ending an episode is never cheaper than one bad step; below -1 is
            # allowed so that ending it can also cost more than flying on
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v <= self.penalty_floor):
                raise ValueError(f"RewardConfig.{name} must be a finite number <= penalty_floor "
                                 f"({self.penalty_floor}), got {v!r}")


@dataclass(frozen=True)
class EnvConfig:
    """Everything that defines one tracking world and episode rule set.

    Attributes:
        area_m: (x, y) size of the rectangular area in metres (paper 4.1: about 11,500 m^2).
        n_obstacles: obstacles scattered from the world seed (boxes, cylinders, spheres, trees); more
            than the area holds (408-480 by world seed for the defaults) is refused when the env is built.
        obstacle_jitter: fractional randomisation of the obstacle count per episode: each reset draws a count
            uniformly from round(n_obstacles * (1 - j)) to round(n_obstacles * (1 + j)), inclusive (0 = always
            ``n_obstacles``, the default, and no draw: the episodes of every other config stay as they were).
        obstacle_clearance_m: minimum gap between an obstacle's footprint and the target's path.
        path_overhangs: beams laid across the target's path above its roof (low branches, gantries:
            sim/world.py ``plan_overhangs``); the target passes under them, the UAV must climb over or
            fly round. 0 (default) adds none and leaves the world as before.
        world_seed: seed of the obstacle layout; None draws a new world from every reset seed.
        target_kind: "vehicle" (a car of boxes) or "person" (cylinder body and sphere head).
        target_speed_mps: target speed along its path.
        speed_jitter: fractional speed randomisation per episode (0 = fixed speed).
        speed_change_step: after this many steps of an episode the target's speed is multiplied by
            ``speed_change_factor`` (0 = never, the default).
        speed_change_factor: the factor applied at ``speed_change_step``.
        random_start: start the target at a random point of its path (else at the path's start).
        mirror_path: "never", "always" or "random" (per episode): mirror the path left-right, which
            swaps its left and right turns.
        path_scale: scales the path's legs (1.0 fits the default area).
        frame_width: camera width in pixels.
        frame_height: camera height in pixels.
        n_frames: frames per observation.
        frame_interval_s: time between frames of one observation (paper 0.1 s).
        action_duration_s: how long one action's velocity is applied (default 0.5 s); the observation's
            frames are the last ``n_frames`` captured ``frame_interval_s`` apart during it.
        physics_dt_s: integration step of the UAV and target motion.
        fov_deg: horizontal field of view (AirSim's default 90).
        camera_pitch_deg: camera pitch, negative looks down.
        max_depth_m: depth clip range; beyond reads as max_depth_m.
        near_plane_m: camera near plane.
        speeds: velocities and yaw rate the actions apply.
        velocity_time_constant_s: first-order lag of the UAV's velocity response (0 = ideal).
        yaw_time_constant_s: first-order lag of the yaw-rate response.
        uav_radius_m: collision radius of the UAV.
        max_altitude_m: ceiling of the altitude band (the floor is the ground: going there collides).
        start_distance_m: initial distance behind the target along its path.
        start_altitude_m: initial altitude of the UAV.
        success_steps: consecutive steps with the target in view that end an episode as a success.
        max_steps: episode truncation (paper 100).
        lost_after_steps: the target is "lost" after this many consecutive steps out of view.
        reward: reward configuration.
        render_width: width of the chase/top view returned by ``render()``.
        render_height: height of that view.
    """

    area_m: tuple[float, float] = (115.0, 100.0)
    n_obstacles: int = 40
    obstacle_jitter: float = 0.0
    obstacle_clearance_m: float = 3.0
    path_overhangs: int = 0
    world_seed: int | None = 0
    target_kind: str = "vehicle"
    target_speed_mps: float = 1.5
    speed_jitter: float = 0.0
    speed_change_step: int = 0
    speed_change_factor: float = 1.0
    random_start: bool = True
    mirror_path: str = "never"
    path_scale: float = 1.0
    frame_width: int = FRAME_WIDTH
    frame_height: int = FRAME_HEIGHT
    n_frames: int = N_FRAMES
    frame_interval_s: float = 0.1
    action_duration_s: float = 0.5
    physics_dt_s: float = 0.1
    fov_deg: float = 90.0
    camera_pitch_deg: float = 0.0
    max_depth_m: float = DEFAULT_MAX_DEPTH_M
    near_plane_m: float = 0.1
    speeds: ActionSpeeds = field(default_factory=ActionSpeeds)
    velocity_time_constant_s: float = 0.7
    yaw_time_constant_s: float = 0.2
    uav_radius_m: float = 0.35
    max_altitude_m: float = 12.0
    start_distance_m: float = 8.0
    start_altitude_m: float = 2.0
    success_steps: int = 50
    max_steps: int = 100
    lost_after_steps: int = 1
    reward: RewardConfig = field(default_factory=RewardConfig)
    render_width: int = 320
    render_height: int = 240

    def __post_init__(self) -> None:
        def positive(name: str, allow_zero: bool = False) -> None:
            v = getattr(self, name)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            ok = ok and (v >= 0 if allow_zero else v > 0)
            if not ok:
                raise ValueError(f"EnvConfig.{name} must be {'>= 0' if allow_zero else '> 0'}, got {v!r}")

        def integer(name: str, minimum: int) -> None:
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < minimum:
                raise ValueError(f"EnvConfig.{name} must be an integer >= {minimum}, got {v!r}")

        if (not isinstance(self.area_m, (tuple, list)) or len(self.area_m) != 2
                or not all(isinstance(a, (int, float)) and a > 0 for a in self.area_m)):
            raise ValueError(f"EnvConfig.area_m must be two positive sizes (x, y), got {self.area_m!r}")
        object.__setattr__(self, "area_m", (float(self.area_m[0]), float(self.area_m[1])))
        integer("n_obstacles", 0)
        integer("path_overhangs", 0)
        integer("speed_change_step", 0)
        integer("frame_width", 8)
        integer("frame_height", 8)
        integer("n_frames", 1)
        integer("success_steps", 1)
        integer("max_steps", 1)
        integer("lost_after_steps", 1)
        integer("render_width", 16)
        integer("render_height", 16)
        for name in ("frame_interval_s", "action_duration_s", "physics_dt_s", "max_depth_m", "near_plane_m",
                     "uav_radius_m", "max_altitude_m", "start_distance_m", "start_altitude_m",
                     "target_speed_mps", "path_scale", "speed_change_factor"):
            positive(name)
        for name in ("obstacle_clearance_m", "speed_jitter", "obstacle_jitter", "velocity_time_constant_s",
                     "yaw_time_constant_s"):
            positive(name, allow_zero=True)
        for name in ("speed_jitter", "obstacle_jitter"):
            if getattr(self, name) >= 1.0:
                raise ValueError(f"EnvConfig.{name} must be in [0, 1), got {getattr(self, name)!r}")
        if not 10.0 <= self.fov_deg <= 170.0:
            raise ValueError(f"EnvConfig.fov_deg must be in [10, 170], got {self.fov_deg!r}")
        if not -89.0 <= self.camera_pitch_deg <= 89.0:
            raise ValueError(f"EnvConfig.camera_pitch_deg must be in [-89, 89], got {self.camera_pitch_deg!r}")
        if self.near_plane_m >= self.max_depth_m:
            raise ValueError("EnvConfig.near_plane_m must be below max_depth_m")
        if self.n_frames * self.frame_interval_s > self.action_duration_s + 1e-9:
            raise ValueError(f"EnvConfig: n_frames * frame_interval_s ({self.n_frames * self.frame_interval_s:g} s)"
                             f" must fit in action_duration_s ({self.action_duration_s:g} s)")
        if self.physics_dt_s > self.frame_interval_s + 1e-12:
            raise ValueError("EnvConfig.physics_dt_s must not exceed frame_interval_s")
        if self.start_altitude_m >= self.max_altitude_m or self.start_altitude_m <= self.uav_radius_m:
            raise ValueError("EnvConfig.start_altitude_m must be inside the altitude band")
        if self.target_kind not in TARGET_KINDS:
            raise ValueError(f"EnvConfig.target_kind must be one of {TARGET_KINDS}, got {self.target_kind!r}")
        if self.mirror_path not in ("never", "always", "random"):
            raise ValueError(f"EnvConfig.mirror_path must be 'never', 'always' or 'random', "
                             f"got {self.mirror_path!r}")
        if self.world_seed is not None and (not isinstance(self.world_seed, int) or self.world_seed < 0):
            raise ValueError(f"EnvConfig.world_seed must be None or an integer >= 0, got {self.world_seed!r}")
        if self.success_steps > self.max_steps:
            raise ValueError("EnvConfig.success_steps must not exceed max_steps")
        if not isinstance(self.speeds, ActionSpeeds):  # a dict is rebuilt by from_dict, not here
            raise ValueError(f"EnvConfig.speeds must be an ActionSpeeds, got {type(self.speeds).__name__}")
        if not isinstance(self.reward, RewardConfig):
            raise ValueError(f"EnvConfig.reward must be a RewardConfig, got {type(self.reward).__name__}")

    @property
    def obstacle_count_range(self) -> tuple[int, int]:
        """The fewest and most obstacles an episode can have (both ``n_obstacles`` without ``obstacle_jitter``)."""
        return (round(self.n_obstacles * (1.0 - self.obstacle_jitter)),
                round(self.n_obstacles * (1.0 + self.obstacle_jitter)))

    @property
    def frame_spec(self) -> FrameSpec:
        """The network-input layout of this env's depth observations."""
        return FrameSpec(self.frame_width, self.frame_height, self.n_frames, self.max_depth_m, "depth")

    def to_dict(self) -> dict[str, Any]:
        """JSON-able fields (nested configs as dicts); ``from_dict`` is its inverse."""
        return config_to_dict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EnvConfig:
        """Inverse of ``to_dict`` by the project's config rule (``ldvrl_runtime.configs``): unknown keys are
        an error naming the valid ones, missing keys take their defaults, and the JSON forms of ``area_m``
        (a list), ``speeds`` and ``reward`` (dicts) are rebuilt from the field annotations."""
        return config_from_dict(cls, d)

    def replace(self, **changes: Any) -> EnvConfig:
        """A copy with ``changes`` applied (type-checked and validated; unknown names are an error)."""
        return dataclasses.replace(self, **{k: check_value(EnvConfig, k, v) for k, v in changes.items()})
