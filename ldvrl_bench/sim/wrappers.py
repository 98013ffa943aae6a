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
DetectorBox            the box comes from a runtime detector (seg, YOLOv4-tiny on RGB or depth) run on
                       the newest frame, instead of the env's segmentation box (the paper's
                       "alternative" framework); per-episode detector statistics
=====================  =========================================================================

Holes read 0 m, not max range: a stereo camera (Intel RealSense, Luxonis OAK, ZED in uint16 mode; ROS
REP 118 for integer depth) streams 0 for "no disparity", so 0 is what a deployed policy would be fed
unless someone filters it. 0 is also the hard case: it reads as "something touching the camera",
where max range would read as "free space" and hide the hole. Use ``hole_value="max"`` for the other.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from ldvrl_runtime.actions import Action, validate_action
from ldvrl_runtime.configs import config_from_dict
from ldvrl_runtime.detectors.base import Detector, detection_to_box
from ldvrl_runtime.detectors.registry import DetectorOptions, build_detector, get_detector, model_summary
from ldvrl_runtime.frames import NO_BOX, OBS_FRAMES_KEY

__all__ = ["WRAPPERS", "ActionLatency", "BoxNoise", "DetectorBox", "DetectorStats", "FrameDrop", "StereoDepthNoise",
           "box_iou", "pool_detector_stats", "wrap"]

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


def box_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two pixel-edge boxes (x1, y1, x2, y2); 0 when either is empty."""
    iw = min(float(a[2]), float(b[2])) - max(float(a[0]), float(b[0]))
    ih = min(float(a[3]), float(b[3])) - max(float(a[1]), float(b[1]))
    inter = max(iw, 0.0) * max(ih, 0.0)
    union = (float(a[2]) - float(a[0])) * (float(a[3]) - float(a[1])) + \
        (float(b[2]) - float(b[0])) * (float(b[3]) - float(b[1])) - inter
    return inter / union if union > 0 else 0.0


def _has_box(box: np.ndarray) -> bool:
    return bool(box[2] > box[0])  # NO_BOX is all -1: x2 > x1 fails


#: Target-distance bins (m) of the pooled detector statistics: the start gap is 8 m.
DISTANCE_BINS_M = (0.0, 4.0, 6.0, 8.0, 10.0, 12.0, math.inf)


@dataclasses.dataclass
class DetectorStats:
    """One episode of a :class:`DetectorBox`: how its detector's boxes compared with the env's true box.

    Counted over the decisions (every observation the policy acts on: reset's and each non-final step's; the
    observation an episode ends with is no decision), the same decisions ``ldvrl-run`` makes on that env seed.

    Attributes:
        env_seed: the episode's reset seed.
        detector: the detector and its model files (``registry.model_summary``: trained or seeded weights).
        true_box: per decision, whether the env's (segmentation) box exists: the target is visible.
        detected: per decision, whether the detector gave a box.
        iou: per decision, IoU of the detector's box with the true box (NaN unless both exist).
        distance_m: per decision, the UAV-target ground distance (``info["target_distance_m"]``).
        detect_ms: per decision, the detector's wall time (ms; the process is shared: a rough figure).
    """

    env_seed: int | None
    detector: str = ""
    true_box: list[bool] = dataclasses.field(default_factory=list)
    detected: list[bool] = dataclasses.field(default_factory=list)
    iou: list[float] = dataclasses.field(default_factory=list)
    distance_m: list[float] = dataclasses.field(default_factory=list)
    detect_ms: list[float] = dataclasses.field(default_factory=list)

    def add(self, true_box: np.ndarray, box: np.ndarray, distance_m: float, detect_ms: float) -> None:
        t, d = _has_box(true_box), _has_box(box)
        self.true_box.append(t)
        self.detected.append(d)
        self.iou.append(box_iou(box, true_box) if t and d else math.nan)
        self.distance_m.append(float(distance_m))
        self.detect_ms.append(float(detect_ms))

    def summary(self) -> dict[str, Any]:
        """The episode's counts and rates (``pool_detector_stats`` of this episode alone, plus its seed)."""
        return {"env_seed": self.env_seed, **pool_detector_stats([self], by_distance=False)}


def _rate(num: int, den: int) -> float | None:
    return num / den if den else None


def pool_detector_stats(stats: Sequence[DetectorStats], *, by_distance: bool = True) -> dict[str, Any]:
    """Detector statistics over every decision of ``stats``.

    Returns:
        decisions; true_boxes (target visible); detections; missed (a true box, no detector box) and
        miss_rate = missed / true_boxes; false_boxes (a detector box, no true box) and false_box_rate =
        false_boxes / decisions without a true box; iou_mean and iou_p10 (10th percentile, linear
        interpolation) over decisions with both boxes (None without any); detect_ms p50 / p90 / p99 / mean;
        with ``by_distance``, the same counts per ``DISTANCE_BINS_M`` bin of the target distance.
    """
    true = np.array([t for s in stats for t in s.true_box], dtype=bool)
    det = np.array([d for s in stats for d in s.detected], dtype=bool)
    iou = np.array([v for s in stats for v in s.iou], dtype=np.float64)
    dist = np.array([v for s in stats for v in s.distance_m], dtype=np.float64)
    ms = np.array([v for s in stats for v in s.detect_ms], dtype=np.float64)

    def counts(sel: np.ndarray) -> dict[str, Any]:
        t, d = true[sel], det[sel]
        both = iou[sel][t & d]
        missed, false = int(np.count_nonzero(t & ~d)), int(np.count_nonzero(d & ~t))
        return {"decisions": int(sel.sum()), "true_boxes": int(t.sum()), "detections": int(d.sum()),
                "missed": missed, "miss_rate": _rate(missed, int(t.sum())),
                "false_boxes": false, "false_box_rate": _rate(false, int((~t).sum())),
                "iou_mean": float(both.mean()) if both.size else None,
                "iou_p10": float(np.percentile(both, 10)) if both.size else None}

    out = counts(np.ones(true.shape, dtype=bool))
    for name, q in (("p50", 50), ("p90", 90), ("p99", 99)):
        out[f"detect_ms_{name}"] = float(np.percentile(ms, q)) if ms.size else None
    out["detect_ms_mean"] = float(ms.mean()) if ms.size else None
    if by_distance:
        edges = DISTANCE_BINS_M
        out["by_distance"] = [{"distance_m": [lo, hi if math.isfinite(hi) else None],
                               **counts((dist >= lo) & (dist < hi))} for lo, hi in zip(edges[:-1], edges[1:],
                                                                                          strict=True)]
    return out


#: The observation key each frame kind a detector reads comes in.
_FRAME_KEYS = {**OBS_FRAMES_KEY, "segmentation": "seg_frames"}


class DetectorBox(gym.Wrapper[Obs, Any, Obs, Any]):
    """The policy sees a runtime detector's box on the newest frame instead of the env's segmentation box.

    This is the paper's "alternative" framework (YOLOv4-tiny boxes for a UAV without a segmentation camera)
    flown in the simulator, and exactly what ``ldvrl-run --detector`` does on the same frames: the detector
    is built by the runtime registry (``ldvrl_runtime.detectors.registry``: a shipped trained YOLO when there
    is one) and its detection becomes the observation's ``bounding_box`` through
    ``ldvrl_runtime.detectors.base.detection_to_box`` (THE box convention; ``NO_BOX`` when nothing is found).

    The episode itself is still judged on the truth: the env's termination ("lost" = the TRUE target out of
    view), reward and success come from its own segmentation box, so a detector that misses costs the policy
    its input, not the episode's bookkeeping. ``info["true_bounding_box"]`` holds the env's box.

    The detector reads the frame kind it was built for, whatever the policy reads: an RGB YOLO under a depth
    policy makes the env render RGB too (the wrapper switches the tracking env to the smallest ``obs_mode``
    holding both, ``"depth+rgb"``, or ``"full"`` for the seg detector) and the observation passed on keeps only
    the keys it had. With ``detector="seg"`` the observations are byte-identical to the env's own.

    Args:
        env: the tracking env, possibly inside other wrappers (frame-noise wrappers inside this one corrupt
            what the detector sees, as a real camera would).
        detector: a registry name: ``seg``, ``yolov4-tiny``, ``yolov4``.
        input_kind: the frames a YOLO reads, ``"rgb"`` or ``"depth"``; None: the policy's (the env's frames).
        on_episode: called with each finished episode's :class:`DetectorStats` (``ldvrl-bench evaluate``).
        **options: ``DetectorOptions`` fields (backend, threads, onnx, cfg, weights, seed, conf_threshold,
            size...; an unknown one is a ValueError naming the valid ones).

    Raises:
        ValueError: an unknown detector, option or input kind, or an env that is not the tracking env.
        FileNotFoundError: a YOLO model file is missing (the message names the command that makes it).
    """

    def __init__(self, env: gym.Env[Obs, Any], detector: str = "seg", input_kind: str | None = None,
                 on_episode: Callable[[DetectorStats], object] | None = None, **options: Any) -> None:
        super().__init__(env)

        cfg = _config(env)
        base = env.unwrapped
        if not hasattr(base, "obs_mode"):
            raise ValueError(f"{type(base).__name__} has no obs_mode: DetectorBox needs the tracking env")
        space = env.observation_space
        self.observation_space = space  # what the policy sees: the keys it had, whatever the env renders
        self._keys = tuple(getattr(space, "spaces", {}))
        if input_kind is None:
            input_kind = "depth" if "depth_frames" in self._keys else "rgb"
        if "target_id" in options:
            raise ValueError("DetectorBox takes the seg detector's target id from the env at each reset")
        self.options = config_from_dict(DetectorOptions, {**options, "input_kind": input_kind,
                                                          "max_depth_m": float(cfg.max_depth_m)},
                                        what="DetectorBox options")
        entry = get_detector(detector)
        self.detector_name = detector
        self.frame_kind = entry.frame_kind(self.options)
        entry.backend(self.options)
        self.frame_key = _FRAME_KEYS[self.frame_kind]
        self._widen(base)
        self._fixed: Detector | None = None if self.frame_kind == "segmentation" else build_detector(
            detector, self.options)
        self.detector = self._fixed
        self.summary = model_summary(detector, self.options)
        self.on_episode = on_episode
        self.stats: DetectorStats | None = None

    def _widen(self, base: Any) -> None:
        """Make the tracking env render ``self.frame_key`` too (module docstring of TrackingEnv: obs modes)."""
        have = set(getattr(base.observation_space, "spaces", {}))
        if self.frame_key in have:
            return
        need = have | {self.frame_key}
        mode = "full" if "seg_frames" in need else "depth+rgb"
        wider = type(base)(config=base.config, obs_mode=mode).observation_space  # the env's own layout
        if not need <= set(wider.spaces):
            raise ValueError(f"obs_mode {mode!r} does not hold {sorted(need)}")
        base.obs_mode, base.observation_space = mode, wider

    def _observe(self, obs: Obs, info: dict[str, Any], decision: bool) -> Obs:
        true_box = np.asarray(obs["bounding_box"], dtype=np.float32)
        t0 = time.perf_counter_ns()
        assert self.detector is not None
        box = detection_to_box(self.detector.detect(obs[self.frame_key][-1]))
        ms = (time.perf_counter_ns() - t0) / 1e6
        if decision and self.stats is not None:
            self.stats.add(true_box, box, float(info.get("target_distance_m", math.nan)), ms)
        info["true_bounding_box"] = true_box
        out = {k: (box if k == "bounding_box" else v) for k, v in obs.items() if k in self._keys}  # env's order
        return out

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Obs, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        if self._fixed is None:
            self.detector = build_detector(self.detector_name, dataclasses.replace(
                self.options, target_id=int(self.env.unwrapped.target_id)))  # type: ignore[attr-defined]
        self.stats = DetectorStats(None if seed is None else int(seed), self.summary)
        return self._observe(obs, info, decision=True), info

    def step(self, action: Any) -> tuple[Obs, Any, bool, bool, dict[str, Any]]:
        obs, r, term, trunc, info = self.env.step(action)
        ended = bool(term or trunc)
        out = self._observe(obs, info, decision=not ended)
        if ended and self.stats is not None:
            info["detector_stats"] = self.stats.summary()
            if self.on_episode is not None:
                self.on_episode(self.stats)
            self.stats = None
        return out, r, term, trunc, info


#: Wrappers by the name a suite condition gives them.
WRAPPERS: dict[str, type[gym.Wrapper[Any, Any, Any, Any]]] = {
    "stereo_depth": StereoDepthNoise, "box_noise": BoxNoise, "frame_drop": FrameDrop,
    "action_latency": ActionLatency, "detector_box": DetectorBox}


def wrap(env: gym.Env[Any, Any], wrappers: tuple[tuple[str, dict[str, Any]], ...]) -> gym.Env[Any, Any]:
    """``env`` inside each named wrapper in turn (the first innermost); ValueError naming an unknown one."""
    for name, kwargs in wrappers:
        if name not in WRAPPERS:
            raise ValueError(f"unknown wrapper {name!r}: choose from {sorted(WRAPPERS)}")
        env = WRAPPERS[name](env, **kwargs)
    return env
