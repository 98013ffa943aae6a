"""``ldvrl-bench dataset detect``: a YOLO / COCO detection dataset rendered by the simulator.

Why: a YOLO that flies must be trained on frames of our target, and the simulator labels its own frames for
free, so we render frames of the target, label them from the segmentation mask and train on them (the trained
detectors in ``weights/`` were trained on this dataset).

What a frame is: one 128x72 capture of the env camera (``World.capture``: TinyRenderer, the env's FOV, near
plane and depth clip), saved as an RGB PNG and as a grey PNG of the uint8 depth code of ``ldvrl_runtime.frames``
(``quantize_depth``: code = round(255 * depth / max_depth_m); code / 255 is what the runtime's YOLO depth input
holds, up to rounding). Its label is the box that the env itself would put in ``obs["bounding_box"]``: THE
``SegMaskDetector(target_id=...)`` with its default ``min_pixels=1`` (the env's rule: one target pixel is
"visible"), read off the same capture's segmentation mask, so the box is pixel-edge exact.

Where frames come from (``DetectDatasetConfig`` fractions), in every world:

* ``random_pose``: the target at a uniform point of its path, facing along it; the UAV at a uniform
  bearing around it, 2-15 m away, 1-4 m up, yawed at the target plus an offset that reaches past the half-FOV
  (target anywhere in view, at the edge, partly outside). Recipes: ``"around"`` (that), ``"occluded"``
  (the UAV put behind an obstacle next to the path, looking at the target past it: partial or full
  occlusion), ``"empty"`` (yawed away from the target: no target in view).
* ``servo_flight`` / ``dqn_flight``: the newest frame of every k-th decision of env episodes flown by the
  servo baseline and by the shipped DQN (``weights/dqn-depth-stack.pt``), so the box statistics include what
  the tracker sees.

Worlds: ``worlds`` obstacle layouts with seeds drawn from ``seed``; the first 70 % (draw order) are train,
then 15 % val, 15 % test, so test frames come from worlds never trained on. Every random stream is seeded by
(seed, world index, source): same config -> byte-identical images, labels and annotations (the manifest's
provenance has a timestamp; its ``files`` table does not). The layout, fixed by the dataset contract and
described in ``datasets/README.md`` (the dataset card): ``<kind>/images/<split>/NNNNNN.png``,
``<kind>/labels/<split>/NNNNNN.txt`` (YOLO), ``annotations/<split>.json`` (COCO), ``manifest.json``.

Speed: ~1.5 ms per random-pose frame, ~8 ms per flight frame (an env step renders 5 frames): N = 6000 takes
about a minute, so there is no ``--resume``: a killed run leaves no half dataset (the folder appears whole,
``fileio.atomic_directory``) and is simply run again.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ldvrl_bench.agents.baselines import ServoPolicy
from ldvrl_bench.agents.common import set_torch_threads
from ldvrl_bench.data.episodes import _recorder
from ldvrl_bench.sim import EnvConfig, TrackingEnv
from ldvrl_bench.sim.episodes import run_episode
from ldvrl_runtime.configs import config_from_dict, config_to_dict
from ldvrl_runtime.detectors import Detection, SegMaskDetector
from ldvrl_runtime.fileio import atomic_directory, check_new_folder
from ldvrl_runtime.frames import INPUT_KINDS, quantize_depth
from ldvrl_runtime.paths import portable_path, shipped_file
from ldvrl_runtime.progress import JobProgress
from ldvrl_runtime.provenance import result_record

#: THE format tag of the manifest (the dataset contract).
DATASET_FORMAT = "ldvrl-detect-dataset v1"
SPLITS = ("train", "val", "test")
SOURCES = ("random_pose", "servo_flight", "dqn_flight")
RECIPES = ("around", "occluded", "empty")
CLASSES = ("target",)
#: COCO category id of the target (COCO ids start at 1); the YOLO txt class id is 0.
CATEGORY_ID = 1
#: The env's visibility rule: ``SegMaskDetector``'s default ``min_pixels`` (TrackingEnv builds it with defaults).
VISIBLE_MIN_PIXELS = 1
#: An "empty" pose looks at least this far past the half-FOV from the target's centre: the car's corners
#: (1.23 m from its centre) are at most asin(1.23 / 2) = 38 deg off its bearing seen from the closest pose
#: (2 m), so 40 keeps the whole car out of view.
EMPTY_MARGIN_DEG = 40.0
#: The default number of worlds: one per 100 frames, at least 3 (one per split), at most 60.
WORLDS_PER_FRAMES = 100
MAX_AUTO_WORLDS = 60


@dataclass(frozen=True)
class DetectDatasetConfig:
    """How a detection dataset is made (stored whole in its manifest; ``from_dict`` is the inverse).

    Attributes:
        n: frames in all (every split, every source).
        seed: the one seed: world seeds, poses and episode seeds are all drawn from it.
        inputs: which image kinds to write, from ``frames.INPUT_KINDS`` (labels are the same for both).
        worlds: how many worlds (obstacle layouts); None = n // 100 clamped to [3, 60].
        split_fractions: train / val / test fractions of the worlds (val and test get at least one each).
        servo_fraction: share of the frames taken along servo-baseline flights.
        dqn_fraction: share taken along flights of the shipped DQN (``dqn_model``).
        flight_stride: a flight keeps the newest frame of every k-th decision (1 = every decision).
        distance_m: range of the UAV-target horizontal distance of random poses.
        altitude_m: range of the UAV altitude of random poses.
        edge_margin_deg: the yaw offset from the target's bearing is uniform in +-(half FOV + this), so the
            target's centre can be at or past the image edge.
        empty_fraction: share of random poses yawed away from the target (no target in the frame).
        occluded_fraction: share of random poses put behind an obstacle next to the path.
        dqn_model: the DQN ``.pt`` that flies the ``dqn_flight`` episodes (None = the shipped one).
        env: the world and camera (``EnvConfig`` fields as a dict; {} = the defaults the DQN was trained on).
    """

    n: int = 6000
    seed: int = 0
    inputs: tuple[str, ...] = INPUT_KINDS
    worlds: int | None = None
    split_fractions: tuple[float, float, float] = (0.70, 0.15, 0.15)
    servo_fraction: float = 0.2
    dqn_fraction: float = 0.2
    flight_stride: int = 2
    distance_m: tuple[float, float] = (2.0, 15.0)
    altitude_m: tuple[float, float] = (1.0, 4.0)
    edge_margin_deg: float = 8.0
    empty_fraction: float = 0.10
    occluded_fraction: float = 0.15
    dqn_model: str | None = None
    env: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.n, int) or isinstance(self.n, bool) or self.n < 3:
            raise ValueError(f"n must be an integer >= 3 (one frame per split at least), got {self.n!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        bad = [k for k in self.inputs if k not in INPUT_KINDS]
        if not self.inputs or bad or len(set(self.inputs)) != len(self.inputs):
            raise ValueError(f"inputs must be distinct kinds from {INPUT_KINDS}, got {list(self.inputs)}")
        if self.worlds is not None and (not isinstance(self.worlds, int) or not 3 <= self.worlds <= self.n):
            raise ValueError(f"worlds must be an integer in [3, n={self.n}] (one world per split at least, one "
                             f"frame per world at least), got {self.worlds!r}")
        fr = self.split_fractions
        if len(fr) != 3 or any(not 0 < f < 1 for f in fr) or abs(sum(fr) - 1.0) > 1e-9:
            raise ValueError(f"split_fractions must be three fractions in (0, 1) that sum to 1, got {list(fr)}")
        for name in ("servo_fraction", "dqn_fraction", "empty_fraction", "occluded_fraction"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {v!r}")
        if self.servo_fraction + self.dqn_fraction > 1.0:
            raise ValueError(f"servo_fraction + dqn_fraction must be <= 1, got "
                             f"{self.servo_fraction} + {self.dqn_fraction}")
        if self.empty_fraction + self.occluded_fraction > 1.0:
            raise ValueError(f"empty_fraction + occluded_fraction must be <= 1, got "
                             f"{self.empty_fraction} + {self.occluded_fraction}")
        if not isinstance(self.flight_stride, int) or self.flight_stride < 1:
            raise ValueError(f"flight_stride must be an integer >= 1, got {self.flight_stride!r}")
        for name, lo in (("distance_m", 0.5), ("altitude_m", 0.5)):
            a, b = getattr(self, name)
            if not lo <= a <= b:
                raise ValueError(f"{name} must be a range (low, high) with {lo} <= low <= high, got ({a}, {b})")
        if not 0.0 <= self.edge_margin_deg <= 45.0:
            raise ValueError(f"edge_margin_deg must be in [0, 45], got {self.edge_margin_deg!r}")

    @property
    def n_worlds(self) -> int:
        """The worlds used (the ``worlds`` rule applied)."""
        if self.worlds is not None:
            return self.worlds
        return min(MAX_AUTO_WORLDS, max(3, self.n // WORLDS_PER_FRAMES), self.n)

    def to_dict(self) -> dict[str, Any]:
        return config_to_dict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DetectDatasetConfig:
        return config_from_dict(cls, d)


@dataclass(frozen=True)
class LabelledFrame:
    """One rendered frame and its label (the box is SegMaskDetector's pixel-edge box, None = no target)."""

    rgb: np.ndarray
    depth_m: np.ndarray
    box: Detection | None
    target_pixels: int
    source: str
    recipe: str


def split_worlds(n_worlds: int, fractions: tuple[float, float, float]) -> dict[str, int]:
    """How many of ``n_worlds`` worlds each split gets: val and test ``round(f * n)``, at least 1; train the rest.

    Example: 60 worlds at 70/15/15 -> 42 / 9 / 9; 3 worlds -> 1 / 1 / 1.
    """
    n_val = max(1, round(fractions[1] * n_worlds))
    n_test = max(1, round(fractions[2] * n_worlds))
    n_train = n_worlds - n_val - n_test
    if n_train < 1:
        raise ValueError(f"{n_worlds} worlds leave no training world at split fractions {list(fractions)}")
    return {"train": n_train, "val": n_val, "test": n_test}


def draw_world_seeds(seed: int, n_worlds: int) -> list[int]:
    """``n_worlds`` distinct world seeds in [0, 2**31 - 1) drawn from ``seed`` (draw order = split order)."""
    rng = np.random.default_rng([seed, 0xD37EC7])
    out: list[int] = []
    while len(out) < n_worlds:
        s = int(rng.integers(2**31 - 1))
        if s not in out:
            out.append(s)
    return out


def frame_quotas(n: int, n_worlds: int) -> list[int]:
    """Frames per world: ``n // n_worlds`` each, the first ``n % n_worlds`` worlds one more."""
    base, extra = divmod(n, n_worlds)
    return [base + (1 if i < extra else 0) for i in range(n_worlds)]


def source_quotas(quota: int, servo_fraction: float, dqn_fraction: float) -> dict[str, int]:
    """One world's frames per source: servo and dqn rounded, the random poses the rest."""
    servo = min(quota, round(quota * servo_fraction))
    dqn = min(quota - servo, round(quota * dqn_fraction))
    return {"random_pose": quota - servo - dqn, "servo_flight": servo, "dqn_flight": dqn}


def yolo_label_line(box: Detection, width: int, height: int) -> str:
    """THE YOLO txt line of a pixel-edge box: ``0 cx cy w h`` normalised to the image, 6 decimals.

    cx = (x1 + x2) / 2 / W, w = (x2 - x1) / W (the dataset contract).
    """
    cx = (box.x1 + box.x2) / 2.0 / width
    cy = (box.y1 + box.y2) / 2.0 / height
    w = (box.x2 - box.x1) / width
    h = (box.y2 - box.y1) / height
    return f"0 {cx:.6f} {cy:.6f} {w:.6f} {h:.6f}\n"


def _encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of a (H, W, 3) RGB or (H, W) grey uint8 image (deterministic: same pixels -> same bytes)."""
    img = image[..., ::-1] if image.ndim == 3 else image  # OpenCV writes BGR
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img))
    if not ok:  # pragma: no cover - OpenCV fails only on unsupported arrays
        raise RuntimeError(f"PNG encoding failed for an image of shape {image.shape}")
    return buf.tobytes()


class _PoseSampler:
    """Random UAV poses around the target in one world (the ``random_pose`` source)."""

    def __init__(self, world: Any, env_cfg: Any, cfg: DetectDatasetConfig, rng: np.random.Generator) -> None:
        self.world = world
        self.env_cfg = env_cfg
        self.cfg = cfg
        self.rng = rng
        self.path = world.path
        obs = world.obstacles
        self.obs_xy = np.array([[o.x, o.y] for o in obs], dtype=float).reshape(-1, 2)
        self.obs_r = np.array([o.radius for o in obs], dtype=float)
        self.obs_h = np.array([o.height for o in obs], dtype=float)
        # path samples every 0.5 m: the target's spot next to an occluding obstacle
        self.path_s = np.arange(0.0, self.path.length, 0.5)
        self.path_xy = np.array([self.path.position(float(s)) for s in self.path_s])
        near = self.path.distance_to(self.obs_xy) < self.obs_r + 12.0 if len(obs) else np.zeros(0, bool)
        self.near_path = np.flatnonzero(near)
        self.half_fov = math.radians(env_cfg.fov_deg) / 2.0

    def _free(self, xyz: np.ndarray) -> bool:
        """The UAV body fits here: inside the area, clear of every obstacle's footprint (below its top)."""
        hx, hy = self.env_cfg.area_m[0] / 2.0 - 1.0, self.env_cfg.area_m[1] / 2.0 - 1.0
        if abs(xyz[0]) > hx or abs(xyz[1]) > hy:
            return False
        if len(self.obs_r) == 0:
            return True
        gap = np.hypot(self.obs_xy[:, 0] - xyz[0], self.obs_xy[:, 1] - xyz[1]) - self.obs_r
        below_top = xyz[2] < self.obs_h + 0.5
        return not bool(np.any((gap < self.env_cfg.uav_radius_m + 0.3) & below_top))

    def sample(self) -> tuple[np.ndarray, float, float, float, str]:
        """(UAV position, UAV yaw, target x, target y, recipe) of one pose; the target is posed in the world."""
        cfg, rng = self.cfg, self.rng
        u = float(rng.uniform())
        recipe = "empty" if u < cfg.empty_fraction else (
            "occluded" if u < cfg.empty_fraction + cfg.occluded_fraction else "around")
        for _ in range(50):
            if recipe == "occluded" and self.near_path.size:
                k = int(self.near_path[int(rng.integers(self.near_path.size))])
                j = int(np.argmin(np.hypot(*(self.path_xy - self.obs_xy[k]).T)))
                s = float(self.path_s[j])
                txy, heading = self.path.pose(s)
                away = self.obs_xy[k] - txy
                bearing = math.atan2(away[1], away[0]) + float(rng.normal(0.0, 0.12))  # a little off the line
                dist = float(np.clip(np.hypot(*away) + self.obs_r[k] + rng.uniform(1.0, 5.0), *cfg.distance_m))
            else:
                s = float(rng.uniform(0.0, self.path.length))
                txy, heading = self.path.pose(s)
                bearing = float(rng.uniform(-math.pi, math.pi))
                dist = float(rng.uniform(*cfg.distance_m))
            alt = float(rng.uniform(*cfg.altitude_m))
            pos = np.array([txy[0] + dist * math.cos(bearing), txy[1] + dist * math.sin(bearing), alt])
            if not self._free(pos):
                continue
            look = math.atan2(txy[1] - pos[1], txy[0] - pos[0])
            if recipe == "empty":  # away from the target: EMPTY_MARGIN_DEG past the half-FOV to straight behind
                off = float(rng.uniform(self.half_fov + math.radians(EMPTY_MARGIN_DEG), math.pi))
                off *= float(rng.choice([-1, 1]))
            else:
                reach = self.half_fov + math.radians(cfg.edge_margin_deg)
                off = float(rng.uniform(-reach, reach))
            yaw = math.atan2(math.sin(look + off), math.cos(look + off))
            self.world.set_target_pose(float(txy[0]), float(txy[1]), float(heading))
            return pos, yaw, float(txy[0]), float(txy[1]), recipe
        raise RuntimeError("no free UAV pose found in 50 draws (the world is too crowded for distance_m / "
                           "altitude_m)")


def _capture(world: Any, env_cfg: Any, pos: np.ndarray, yaw: float) -> Any:
    """The env camera's frame from a UAV at ``pos`` / ``yaw`` (the eye placed exactly as TrackingEnv does)."""
    world.set_uav_pose(pos, yaw)
    fwd = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    eye = pos + fwd * (env_cfg.uav_radius_m + 0.05)
    return world.capture(eye, yaw, math.radians(env_cfg.camera_pitch_deg), env_cfg.frame_width,
                         env_cfg.frame_height, env_cfg.fov_deg, env_cfg.near_plane_m, env_cfg.max_depth_m)


def _label(seg: np.ndarray, detector: SegMaskDetector) -> tuple[Detection | None, int]:
    """(the env's box, the target's pixel count) of one segmentation mask."""
    return detector.detect(seg), int(np.count_nonzero(detector.target_pixels(seg)))


def random_pose_frames(world: Any, env_cfg: Any, cfg: DetectDatasetConfig, count: int,
                       rng: np.random.Generator) -> Iterator[LabelledFrame]:
    """``count`` labelled frames from random poses around the target in ``world``."""
    sampler = _PoseSampler(world, env_cfg, cfg, rng)
    det = SegMaskDetector(target_id=world.target_id, min_pixels=VISIBLE_MIN_PIXELS)
    for _ in range(count):
        pos, yaw, _, _, recipe = sampler.sample()
        img = _capture(world, env_cfg, pos, yaw)
        box, px = _label(img.seg, det)
        yield LabelledFrame(img.rgb.copy(), img.depth_m.copy(), box, px, "random_pose", recipe)


class _FlightCollector:
    """Keeps the newest frame of every ``stride``-th observation of one episode until ``count`` are taken."""

    def __init__(self, env: Any, source: str, count: int, stride: int, taken: list[LabelledFrame]) -> None:
        self.env, self.source, self.count, self.stride, self.taken = env, source, count, stride, taken
        self.decision = 0
        self.detector: SegMaskDetector | None = None

    def __call__(self, obs: dict[str, np.ndarray]) -> bool:
        """Look at one observation; True once ``count`` frames are taken (which stops the episode)."""
        if self.decision % self.stride == 0 and len(self.taken) < self.count:
            if self.detector is None:  # the target's id is known once the env has reset
                self.detector = SegMaskDetector(target_id=self.env.target_id, min_pixels=VISIBLE_MIN_PIXELS)
            box, px = _label(obs["seg_frames"][-1], self.detector)
            self.taken.append(LabelledFrame(obs["rgb_frames"][-1].copy(), obs["depth_frames"][-1].copy(), box, px,
                                            self.source, self.source.split("_")[0]))
        self.decision += 1
        return len(self.taken) >= self.count

    def on_step(self, step: Any) -> bool:
        """``run_episode``'s ``on_step``: the step's observation."""
        return self(step.obs)


def flight_frames(env: Any, policy: Callable[[dict[str, np.ndarray]], int], source: str, count: int, stride: int,
                  rng: np.random.Generator, max_episodes: int = 200) -> Iterator[LabelledFrame]:
    """``count`` labelled frames along episodes of ``policy`` in ``env`` (obs_mode "full"): the newest frame
    of every ``stride``-th observation (the reset's first), episodes from env seeds drawn from ``rng``."""
    taken: list[LabelledFrame] = []
    for _ in range(max_episodes):
        if len(taken) >= count:
            break
        keep = _FlightCollector(env, source, count, stride, taken)
        reset = getattr(policy, "reset", None)
        if callable(reset):
            reset()
        run_episode(env, policy, int(rng.integers(2**31 - 1)), on_reset=keep, on_step=keep.on_step)
    if len(taken) < count:  # pragma: no cover - every episode yields its first observation at least
        raise RuntimeError(f"{source}: {max_episodes} episodes gave {len(taken)} of {count} frames")
    yield from taken


def _dqn_policy(model: str | None) -> tuple[Callable[[dict[str, np.ndarray]], int], dict[str, Any], dict[str, Any]]:
    """(action of obs, env config dict, description) of the DQN that flies the ``dqn_flight`` episodes."""
    set_torch_threads(1)  # one decision at a time: more threads only contend (and 1 thread is deterministic)
    path = model if model is not None else str(shipped_file("dqn-depth-stack.pt"))
    act, _, env_config, desc = _recorder(path)
    return act, env_config, desc


def generate_frames(cfg: DetectDatasetConfig,
                    on_frame: Callable[[str, int, LabelledFrame], None]) -> dict[str, Any]:
    """Render and label every frame of ``cfg``, calling ``on_frame(split, world_seed, frame)`` in order.

    Returns:
        {"world_seeds": {split: [...]}, "flight_models": {...}, "env_config": {...}}.
    """
    n_worlds = cfg.n_worlds
    seeds = draw_world_seeds(cfg.seed, n_worlds)
    per_split = split_worlds(n_worlds, cfg.split_fractions)
    split_of = [s for s in SPLITS for _ in range(per_split[s])]
    quotas = frame_quotas(cfg.n, n_worlds)
    env_cfg = EnvConfig.from_dict(dict(cfg.env))
    servo = ServoPolicy(width=env_cfg.frame_width, height=env_cfg.frame_height)
    dqn: tuple[Callable[[dict[str, np.ndarray]], int], dict[str, Any], dict[str, Any]] | None = None
    models: dict[str, Any] = {"servo_flight": {"policy": "servo"}}
    for i, (split, ws, quota) in enumerate(zip(split_of, seeds, quotas, strict=True)):
        q = source_quotas(quota, cfg.servo_fraction, cfg.dqn_fraction)
        world_cfg = env_cfg.replace(world_seed=ws)
        if q["random_pose"] or q["servo_flight"]:
            env = TrackingEnv(config=world_cfg, obs_mode="full")
            try:
                env.reset(seed=0)  # builds the world (the layout depends on world_seed only)
                rng = np.random.default_rng([cfg.seed, i, 0])
                for fr in random_pose_frames(env.world, world_cfg, cfg, q["random_pose"], rng):
                    on_frame(split, ws, fr)
                rng = np.random.default_rng([cfg.seed, i, 1])
                for fr in flight_frames(env, servo, "servo_flight", q["servo_flight"], cfg.flight_stride, rng):
                    on_frame(split, ws, fr)
            finally:
                env.close()
        if q["dqn_flight"]:
            if dqn is None:
                dqn = _dqn_policy(cfg.dqn_model)
                desc = dict(dqn[2])
                if isinstance(desc.get("model"), str):  # the manifest names no folder of this machine
                    desc["model"] = portable_path(desc["model"])
                models["dqn_flight"] = desc
            act, dqn_env, _ = dqn
            # the DQN flies the env it was trained in (its own config), in this world
            env = TrackingEnv(config=EnvConfig.from_dict(dict(dqn_env)).replace(world_seed=ws), obs_mode="full")
            try:
                rng = np.random.default_rng([cfg.seed, i, 2])
                for fr in flight_frames(env, act, "dqn_flight", q["dqn_flight"], cfg.flight_stride, rng):
                    on_frame(split, ws, fr)
            finally:
                env.close()
    world_seeds = {s: [ws for ws, sp in zip(seeds, split_of, strict=True) if sp == s] for s in SPLITS}
    return {"world_seeds": world_seeds, "flight_models": models, "env_config": env_cfg.to_dict()}


class _DatasetWriter:
    """Writes frames into the contract's layout under ``root`` and keeps the sha256 of every file."""

    def __init__(self, root: Path, cfg: DetectDatasetConfig, width: int, height: int, max_depth_m: float) -> None:
        self.root = root
        self.cfg = cfg
        self.width, self.height, self.max_depth_m = width, height, max_depth_m
        self.files: dict[str, str] = {}
        self.coco: dict[str, dict[str, list[dict[str, Any]]]] = {s: {"images": [], "annotations": []} for s in SPLITS}
        self.counts = {s: {src: 0 for src in SOURCES} for s in SPLITS}
        self.recipes = {r: 0 for r in (*RECIPES, "servo", "dqn")}
        self.boxes: dict[str, list[tuple[float, float]]] = {s: [] for s in SPLITS}
        self.empty = {s: 0 for s in SPLITS}
        self.next_id = 1
        for kind in cfg.inputs:
            for sub in ("images", "labels"):
                for s in SPLITS:
                    (root / kind / sub / s).mkdir(parents=True, exist_ok=True)
        (root / "annotations").mkdir(parents=True, exist_ok=True)

    def write(self, rel: str, data: bytes) -> None:
        """Write one file (plain: the whole folder becomes visible at once, ``atomic_directory``)."""
        with open(self.root / rel, "wb") as fh:
            fh.write(data)
        self.files[rel] = hashlib.sha256(data).hexdigest()

    def add(self, split: str, world_seed: int, fr: LabelledFrame) -> None:
        image_id = self.next_id
        self.next_id += 1
        stem = f"{image_id:06d}"
        label = b"" if fr.box is None else yolo_label_line(fr.box, self.width, self.height).encode("ascii")
        for kind in self.cfg.inputs:
            img = fr.rgb if kind == "rgb" else quantize_depth(fr.depth_m, self.max_depth_m)
            self.write(f"{kind}/images/{split}/{stem}.png", _encode_png(img))
            self.write(f"{kind}/labels/{split}/{stem}.txt", label)
        self.coco[split]["images"].append({"id": image_id, "file_name": f"{stem}.png", "width": self.width,
                                           "height": self.height, "world_seed": world_seed, "source": fr.source,
                                           "recipe": fr.recipe, "target_pixels": fr.target_pixels})
        if fr.box is not None:
            b = fr.box
            w, h = b.x2 - b.x1, b.y2 - b.y1
            self.coco[split]["annotations"].append({"id": image_id, "image_id": image_id, "category_id": CATEGORY_ID,
                                                    "bbox": [b.x1, b.y1, w, h], "area": w * h, "iscrowd": 0})
            self.boxes[split].append((w, h))
        else:
            self.empty[split] += 1
        self.counts[split][fr.source] += 1
        self.recipes[fr.recipe] += 1

    def write_annotations(self) -> None:
        for s in SPLITS:
            doc = {"info": {"description": f"{DATASET_FORMAT}, split {s}"}, "images": self.coco[s]["images"],
                   "annotations": self.coco[s]["annotations"],
                   "categories": [{"id": CATEGORY_ID + i, "name": c} for i, c in enumerate(CLASSES)]}
            self.write(f"annotations/{s}.json", (json.dumps(doc, indent=1) + "\n").encode("utf-8"))


def box_size_histogram(boxes: dict[str, list[tuple[float, float]]], path: Path) -> None:
    """The dataset card's figure: box width and height histograms (pixels) per split."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
    for ax, j, name, top in ((axes[0], 0, "width", 128), (axes[1], 1, "height", 72)):
        bins = np.arange(0, top + 5, 4)
        for s in SPLITS:
            v = [b[j] for b in boxes[s]]
            if v:
                ax.hist(v, bins=bins, histtype="step", label=f"{s} ({len(v)})", density=True)
        ax.set_xlabel(f"box {name} (px of {top})")
        ax.set_ylabel("density")
        if any(boxes.values()):
            ax.legend(fontsize=8)
    fig.suptitle("Target box sizes (frames with a target)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90, metadata={"Software": None})
    plt.close(fig)


def size_summary(boxes: list[tuple[float, float]]) -> dict[str, Any]:
    """Box-size statistics of one split: quantiles of width, height and sqrt(area), and the tiny-box counts."""
    if not boxes:
        return {"boxes": 0}
    a = np.asarray(boxes, dtype=float)
    side = np.sqrt(a[:, 0] * a[:, 1])
    q = (0.05, 0.5, 0.95)
    return {"boxes": len(boxes),
            "width_px_p5_p50_p95": [round(float(x), 1) for x in np.quantile(a[:, 0], q)],
            "height_px_p5_p50_p95": [round(float(x), 1) for x in np.quantile(a[:, 1], q)],
            "sqrt_area_px_p5_p50_p95": [round(float(x), 1) for x in np.quantile(side, q)],
            "area_below_4x4_px": int(np.sum(side < 4)), "area_below_8x8_px": int(np.sum(side < 8))}


def _card(manifest: dict[str, Any], summaries: dict[str, Any]) -> str:
    n = manifest["n_images"]
    lines = [f"# Detection dataset ({DATASET_FORMAT})", "",
             f"Made by `{manifest['command']}`. Frames of the simulator's camera, 128x72, labelled from the "
             f"segmentation mask by `SegMaskDetector` (the env's box; visible = at least {VISIBLE_MIN_PIXELS} "
             "target pixel). The card of the dataset as a whole is `datasets/README.md` in the repository.", "",
             "| split | worlds | images | random_pose | servo_flight | dqn_flight | no target | boxes < 8x8 px |",
             "|---|---|---|---|---|---|---|---|"]
    for s in SPLITS:
        c = manifest["counts"][s]
        lines.append(f"| {s} | {len(manifest['world_seeds'][s])} | {n[s]} | {c['random_pose']} | "
                     f"{c['servo_flight']} | {c['dqn_flight']} | {manifest['empty_images'][s]} | "
                     f"{summaries[s].get('area_below_8x8_px', 0)} |")
    lines += ["", f"Random-pose recipes: {json.dumps(manifest['recipes'])}.", "",
              "Box sizes per split (5th / 50th / 95th percentile):", ""]
    for s in SPLITS:
        lines.append(f"- {s}: {json.dumps(summaries[s])}")
    lines += ["", "![box sizes](box_sizes.png)", ""]
    return "\n".join(lines)


def regenerate_command(cfg: DetectDatasetConfig, out: str = "DIR") -> str:
    """The ``ldvrl-bench dataset detect`` command line that makes ``cfg`` (options at their defaults left out).

    Raises:
        ValueError: ``cfg`` changes a field the command line has no option for (build it from Python then).
    """
    default = DetectDatasetConfig(n=cfg.n, seed=cfg.seed, inputs=cfg.inputs, worlds=cfg.worlds,
                                  flight_stride=cfg.flight_stride)
    if cfg != default:
        raise ValueError("this DetectDatasetConfig sets fields that `ldvrl-bench dataset detect` has no option for")
    kind = "both" if set(cfg.inputs) == set(INPUT_KINDS) else cfg.inputs[0]
    cmd = f"ldvrl-bench dataset detect --n {cfg.n} --seed {cfg.seed} --input {kind}"
    if cfg.worlds is not None:
        cmd += f" --worlds {cfg.worlds}"
    if cfg.flight_stride != 2:
        cmd += f" --stride {cfg.flight_stride}"
    return f"{cmd} --out {out}"


def build_detect_dataset(cfg: DetectDatasetConfig, out: str | os.PathLike[str], *,
                         progress: bool = False) -> dict[str, Any]:
    """Render, label and write the dataset of ``cfg`` into ``out`` (a missing or empty folder).

    Args:
        cfg: what to make.
        out: the dataset folder; refused when it holds files (never overwritten).
        progress: show a progress bar (frames).

    Returns:
        The manifest (also written to ``out/manifest.json``).

    Raises:
        ValueError: ``out`` is a file or a non-empty folder.
    """
    dest = check_new_folder(out, force=False)
    env_cfg = EnvConfig.from_dict(dict(cfg.env))
    bar = None
    if progress:
        bar = JobProgress("dataset detect", cfg.n, "frames")
    try:  # the card names no folder, so that the same config gives the same bytes wherever it is written
        command = regenerate_command(cfg)
    except ValueError:
        command = "build_detect_dataset(DetectDatasetConfig.from_dict(manifest['config']['dataset']), DIR)"
    try:
        with atomic_directory(dest) as tmp:
            writer = _DatasetWriter(tmp, cfg, env_cfg.frame_width, env_cfg.frame_height, env_cfg.max_depth_m)

            def on_frame(split: str, world_seed: int, fr: LabelledFrame) -> None:
                writer.add(split, world_seed, fr)
                if bar is not None:
                    bar.update(1)

            made = generate_frames(cfg, on_frame)
            writer.write_annotations()
            summaries = {s: size_summary(writer.boxes[s]) for s in SPLITS}
            box_size_histogram(writer.boxes, tmp / "box_sizes.png")
            writer.files["box_sizes.png"] = hashlib.sha256((tmp / "box_sizes.png").read_bytes()).hexdigest()
            n_images = {s: len(writer.coco[s]["images"]) for s in SPLITS}
            sources = {src: sum(writer.counts[s][src] for s in SPLITS) for src in SOURCES}
            manifest: dict[str, Any] = {
                "format": DATASET_FORMAT, "classes": list(CLASSES),
                "image_size": [env_cfg.frame_width, env_cfg.frame_height], "inputs": list(cfg.inputs),
                "seed": cfg.seed, "n_images": n_images, "world_seeds": made["world_seeds"],
                "depth_encoding": (f"uint8 codes of ldvrl_runtime.frames: code = round(255 * clip(depth_m / "
                                   f"{env_cfg.max_depth_m:g}, 0, 1)); depth_m = code / 255 * {env_cfg.max_depth_m:g} "
                                   "(frames.dequantize_depth)"),
                "max_depth_m": env_cfg.max_depth_m, "sources": sources, "counts": writer.counts,
                "recipes": writer.recipes, "empty_images": writer.empty,
                "visible_min_pixels": VISIBLE_MIN_PIXELS, "box_sizes": summaries,
                "flight_models": made["flight_models"], "command": command,
                "config": {"dataset": cfg.to_dict(), "env": made["env_config"]},
            }
            card = _card(manifest, summaries)
            writer.write("README.md", card.encode("utf-8"))
            manifest["files"] = dict(sorted(writer.files.items()))
            manifest["content_sha256"] = content_digest(manifest["files"])
            manifest["provenance"] = result_record("dataset-detect", None, config=cfg.to_dict(), seed=cfg.seed)
            manifest["provenance"].pop("results")
            (tmp / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
            os.sync()  # one flush of every file written above, before the folder is renamed into place
    finally:
        if bar is not None:
            bar.close()
    return manifest


def content_digest(files: dict[str, str]) -> str:
    """sha256 of the ``files`` table (path and sha256 per line, sorted): the same for the same images and labels,
    whenever they were made (the manifest itself also holds a timestamp)."""
    text = "".join(f"{k} {v}\n" for k, v in sorted(files.items()))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()
