"""Sensor realism as Gymnasium wrappers: what a real stereo camera, detector, link and autopilot add.

A change to what the agent observes (or to when its action lands) is a wrapper around ``TrackingEnv``,
never a constructor flag: the simulator stays the one clean truth, and any policy (learned or servo)
can be flown through any stack of these. Each wrapper draws its randomness from a generator seeded at
``reset(seed=s)`` from ``(s, its own salt)``, so an episode is reproducible from its reset seed and two
wrappers never share a stream. Observations are the env's own (``depth_frames`` in metres, oldest
first; ``bounding_box`` in pixels, ``NO_BOX`` = all -1 when nothing is detected).

=====================  =========================================================================
wrapper                effect
=====================  =========================================================================
StereoDepthNoise       noise with sigma = k z^2 (stereo depth error grows with distance squared),
                       missing pixels ("holes") at random and at depth edges, set to 0 m
BoxNoise               box corners jittered (Gaussian, px) and clipped to the image; a detection
                       missed now and then (NO_BOX)
FrameDrop              now and then a frame of the stack repeats the one before it (a dropped frame)
ActionLatency          each action lands one step late (the first step hovers)
=====================  =========================================================================

Holes read 0 m, not max range: a stereo camera (Intel RealSense, Luxonis OAK, ZED in uint16 mode; ROS
REP 118 for integer depth) streams 0 for "no disparity", so 0 is what a deployed policy would be fed
unless someone filters it. 0 is also the hard case: it reads as "something touching the camera",
where max range would read as "free space" and hide the hole. Use ``hole_value="max"`` for the other.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from ldvrl_runtime.actions import Action, validate_action
from ldvrl_runtime.frames import NO_BOX

__all__ = ["WRAPPERS", "ActionLatency", "BoxNoise", "FrameDrop", "StereoDepthNoise", "wrap"]

Obs = dict[str, np.ndarray]


def _episode_rng(seed: int | None, salt: int, fallback: np.random.Generator) -> np.random.Generator:
    """The wrapper's generator for one episode: from (reset seed, salt), or from the env's own stream."""
    if seed is None:
        seed = int(fallback.integers(2**31 - 1))
    return np.random.default_rng([int(seed), salt])


def _config(env: gym.Env[Any, Any]) -> Any:
    """The ``EnvConfig`` of the tracking env inside ``env`` (frame size, depth range)."""
    cfg = getattr(env.unwrapped, "config", None)
    if cfg is None:
        raise ValueError(f"{type(env.unwrapped).__name__} has no config: these wrappers need the tracking env")
    return cfg


class _ObservationNoise(gym.Wrapper[Obs, Any, Obs, Any]):
    """Base: apply ``self.corrupt(obs)`` to every observation, reset's first one included."""

    salt = 0

    def __init__(self, env: gym.Env[Obs, Any]) -> None:
        super().__init__(env)
        self.rng = np.random.default_rng([0, self.salt])

    def corrupt(self, obs: Obs) -> Obs:  # pragma: no cover - abstract
        raise NotImplementedError

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Obs, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self.rng = _episode_rng(seed, self.salt, self.env.unwrapped.np_random)
        return self.corrupt(obs), info

    def step(self, action: Any) -> tuple[Obs, Any, bool, bool, dict[str, Any]]:
        obs, r, term, trunc, info = self.env.step(action)
        return self.corrupt(obs), r, term, trunc, info


class StereoDepthNoise(_ObservationNoise):
    """Depth like a stereo camera's: error growing with distance squared, and holes.

    Stereo depth is z = f b / disparity; a disparity error of e px gives a depth error of about
    z^2 e / (f b), so the noise's standard deviation is ``k * z^2`` (k in 1/m). Pixels at the clip
    range (sky, beyond range) are left as they are. Noisy depths are clipped to [0, max_depth_m].

    Args:
        env: the tracking env (observations with ``depth_frames``).
        k_per_m: sigma = k z^2 (default 0.005: 0.02 m at 2 m, 0.5 m at 10 m).
        hole_fraction: probability of a hole at any pixel.
        edge_hole_fraction: probability of a hole at a depth edge (a jump of more than ``edge_jump_m``
            to the left neighbour), where stereo matching fails on occlusion.
        edge_jump_m: the jump that makes an edge.
        hole_value: "zero" (what stereo cameras stream for no data, default) or "max" (max range).
    """

    salt = 0xD3
    HOLE_VALUES = ("zero", "max")

    def __init__(self, env: gym.Env[Obs, Any], k_per_m: float = 0.005, hole_fraction: float = 0.01,
                 edge_hole_fraction: float = 0.5, edge_jump_m: float = 1.0, hole_value: str = "zero") -> None:
        super().__init__(env)
        if hole_value not in self.HOLE_VALUES:
            raise ValueError(f"hole_value must be one of {self.HOLE_VALUES}, got {hole_value!r}")
        for name, v in (("hole_fraction", hole_fraction), ("edge_hole_fraction", edge_hole_fraction)):
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {v!r}")
        if k_per_m < 0 or edge_jump_m <= 0:
            raise ValueError(f"k_per_m must be >= 0 and edge_jump_m > 0, got {k_per_m!r}, {edge_jump_m!r}")
        self.k_per_m = k_per_m
        self.hole_fraction = hole_fraction
        self.edge_hole_fraction = edge_hole_fraction
        self.edge_jump_m = edge_jump_m
        self.hole_value = hole_value
        self.max_depth_m = float(_config(env).max_depth_m)

    def corrupt(self, obs: Obs) -> Obs:
        d = np.asarray(obs["depth_frames"], dtype=np.float32)
        in_range = d < self.max_depth_m
        noisy = d + (self.k_per_m * d * d) * self.rng.standard_normal(d.shape).astype(np.float32)
        out = np.where(in_range, np.clip(noisy, 0.0, self.max_depth_m), d).astype(np.float32)
        edge = np.zeros(d.shape, dtype=bool)
        edge[..., 1:] = np.abs(np.diff(d, axis=-1)) > self.edge_jump_m
        u = self.rng.random(d.shape)
        holes = (u < self.hole_fraction) | (edge & (u < self.edge_hole_fraction))
        out[holes] = 0.0 if self.hole_value == "zero" else self.max_depth_m
        return {**obs, "depth_frames": out}


class BoxNoise(_ObservationNoise):
    """A detector's box: corners jittered, clipped to the image, and now and then no box at all.

    Args:
        env: the tracking env.
        jitter_px: standard deviation of the Gaussian added to each corner, pixels.
        miss_prob: probability that a visible target gets no box (``NO_BOX``).
    """

    salt = 0xB0

    def __init__(self, env: gym.Env[Obs, Any], jitter_px: float = 2.0, miss_prob: float = 0.05) -> None:
        super().__init__(env)
        if jitter_px < 0 or not 0.0 <= miss_prob <= 1.0:
            raise ValueError(f"jitter_px must be >= 0 and miss_prob in [0, 1], got {jitter_px!r}, {miss_prob!r}")
        self.jitter_px = jitter_px
        self.miss_prob = miss_prob
        cfg = _config(env)
        self.width, self.height = int(cfg.frame_width), int(cfg.frame_height)

    def corrupt(self, obs: Obs) -> Obs:
        box = np.asarray(obs["bounding_box"], dtype=np.float32)
        if not box[2] > box[0]:  # nothing visible: stays NO_BOX
            return obs
        if self.rng.random() < self.miss_prob:
            return {**obs, "bounding_box": NO_BOX.copy()}
        b = box + self.jitter_px * self.rng.standard_normal(4).astype(np.float32)
        x1, x2 = sorted(np.clip(b[[0, 2]], 0.0, self.width))
        y1, y2 = sorted(np.clip(b[[1, 3]], 0.0, self.height))
        # a box keeps at least one pixel: jitter never turns a detection into "nothing there"
        x2, y2 = max(x2, min(x1 + 1.0, self.width)), max(y2, min(y1 + 1.0, self.height))
        x1, y1 = min(x1, x2 - 1.0), min(y1, y2 - 1.0)
        return {**obs, "bounding_box": np.array([x1, y1, x2, y2], dtype=np.float32)}


class FrameDrop(_ObservationNoise):
    """A dropped frame now and then: that frame of the stack repeats the one before it (a stale frame).

    Args:
        env: the tracking env.
        drop_prob: probability that a frame (other than the oldest of the stack) is a repeat.
    """

    salt = 0xF4

    def __init__(self, env: gym.Env[Obs, Any], drop_prob: float = 0.1) -> None:
        super().__init__(env)
        if not 0.0 <= drop_prob <= 1.0:
            raise ValueError(f"drop_prob must be in [0, 1], got {drop_prob!r}")
        self.drop_prob = drop_prob

    def corrupt(self, obs: Obs) -> Obs:
        keys = [k for k in ("depth_frames", "rgb_frames", "seg_frames") if k in obs]
        n = obs[keys[0]].shape[0]
        drops = np.asarray(self.rng.random(n) < self.drop_prob, dtype=bool)
        drops[0] = False
        if not drops.any():
            return obs
        out = dict(obs)
        for k in keys:
            f = np.array(obs[k], copy=True)
            for i in range(1, n):
                if drops[i]:
                    f[i] = f[i - 1]  # in order, so two drops in a row repeat the same older frame
            out[k] = f
        return out


class ActionLatency(gym.Wrapper[Obs, Any, Obs, Any]):
    """One step of action latency: the action chosen at step t is applied at step t + 1.

    The first step of an episode applies ``Action.HOVER`` (nothing was commanded before it).
    """

    def __init__(self, env: gym.Env[Obs, Any]) -> None:
        super().__init__(env)
        self.pending = int(Action.HOVER)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Obs, dict[str, Any]]:
        self.pending = int(Action.HOVER)
        return self.env.reset(seed=seed, options=options)

    def step(self, action: Any) -> tuple[Obs, Any, bool, bool, dict[str, Any]]:
        applied, self.pending = self.pending, validate_action(action)  # a bad id fails now, not a step later
        return self.env.step(applied)


#: Wrappers by the name a suite condition gives them.
WRAPPERS: dict[str, type[gym.Wrapper[Any, Any, Any, Any]]] = {
    "stereo_depth": StereoDepthNoise, "box_noise": BoxNoise, "frame_drop": FrameDrop,
    "action_latency": ActionLatency}


def wrap(env: gym.Env[Any, Any], wrappers: tuple[tuple[str, dict[str, Any]], ...]) -> gym.Env[Any, Any]:
    """``env`` inside each named wrapper in turn (the first innermost); ValueError naming an unknown one."""
    for name, kwargs in wrappers:
        if name not in WRAPPERS:
            raise ValueError(f"unknown wrapper {name!r}: choose from {sorted(WRAPPERS)}")
        env = WRAPPERS[name](env, **kwargs)
    return env
