"""The recorded sample of simulator frames the detection benchmarks run on (``datasets/*.npz``).

One file holds, for ``N`` consecutive simulator steps, the newest frame of each observation:

* ``depth_u8`` (N, 72, 128) uint8: depth quantised over [0, ``max_depth_m``] with
  ``ldvrl_runtime.frames.quantize_depth`` (the project's dataset convention; error <= 0.04 m);
* ``rgb`` (N, 72, 128, 3) uint8;
* ``seg`` (N, 72, 128) int32 body ids;
* ``bounding_box`` (N, 4) float32 (the simulator's box; all -1 when the target is not visible);
* ``target_id`` (N,) int32 (the target's body id in ``seg``);
* ``meta``: a JSON string (seed, frame count, policy, simulator config, versions).

The zip is written with fixed timestamps, so the same seed gives the same bytes.
``ldvrl-bench dataset record --out datasets/sim_sample.npz --frames 96 --seed 0`` regenerates it. The shipped
copy is found through ``ldvrl_runtime.paths.datasets_dir()`` (the checkout's ``datasets/``, or the installed
package data), so the benchmarks' default works from any directory.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ldvrl_bench.agents.baselines import make_policy
from ldvrl_bench.sim import EnvConfig, TrackingEnv
from ldvrl_bench.sim.episodes import EpisodeStep, run_episode
from ldvrl_runtime import paths
from ldvrl_runtime.detectors.model_files import check_not_pointer, regenerate_command
from ldvrl_runtime.fileio import atomic_open
from ldvrl_runtime.frames import DEFAULT_MAX_DEPTH_M, FRAME_KINDS, dequantize_depth, quantize_depth
from ldvrl_runtime.provenance import versions

#: File name of the shipped sample in ``paths.datasets_dir()``.
SAMPLE_NAME = "sim_sample.npz"
DEFAULT_FRAMES = 96
DEFAULT_SEED = 0
FORMAT = "ldvrl-bench detection sample v1"


@dataclass
class FrameSample:
    """Frames for the detection benchmarks.

    Attributes:
        depth_m: (N, H, W) float32 depth in metres (dequantised).
        rgb: (N, H, W, 3) uint8.
        seg: (N, H, W) int32 body ids.
        boxes: (N, 4) float32 boxes from the simulator (-1 = not visible).
        target_ids: (N,) int32.
        meta: recording metadata.
    """

    depth_m: np.ndarray
    rgb: np.ndarray
    seg: np.ndarray
    boxes: np.ndarray
    target_ids: np.ndarray
    meta: dict[str, Any]

    def __len__(self) -> int:
        return int(self.seg.shape[0])

    def frames(self, input_kind: str) -> list[np.ndarray]:
        """The frames of one kind (one of ``ldvrl_runtime.frames.FRAME_KINDS``) as a list."""
        if input_kind not in FRAME_KINDS:
            raise ValueError(f"input kind must be one of {FRAME_KINDS}, got {input_kind!r}")
        src = dict(zip(FRAME_KINDS, (self.depth_m, self.rgb, self.seg), strict=True))[input_kind]
        return [np.ascontiguousarray(f) for f in src]

    @property
    def visible(self) -> np.ndarray:
        """(N,) bool: the target is visible in frame i."""
        return self.boxes[:, 2] > self.boxes[:, 0]


def default_sample() -> Path:
    """The shipped sample: ``ldvrl_runtime.paths.datasets_dir() / "sim_sample.npz"``."""
    return paths.datasets_dir() / SAMPLE_NAME


def save_sample(path: str | os.PathLike[str], *, depth_m: np.ndarray, rgb: np.ndarray, seg: np.ndarray,
                boxes: np.ndarray, target_ids: np.ndarray, meta: dict[str, Any],
                max_depth_m: float = DEFAULT_MAX_DEPTH_M) -> Path:
    """Write a sample as a deterministic compressed ``.npz``.

    Args:
        path: destination.
        depth_m: (N, H, W) depth in metres.
        rgb: (N, H, W, 3) uint8.
        seg: (N, H, W) integer ids.
        boxes: (N, 4) boxes.
        target_ids: (N,) target ids.
        meta: JSON-serialisable metadata.
        max_depth_m: quantisation range of the depth.

    Returns:
        The written path.
    """
    n = len(seg)
    arrays = {
        "depth_u8": quantize_depth(depth_m, max_depth_m),
        "rgb": np.asarray(rgb, dtype=np.uint8),
        "seg": np.asarray(seg, dtype=np.int32),
        "bounding_box": np.asarray(boxes, dtype=np.float32).reshape(n, 4),
        "target_id": np.asarray(target_ids, dtype=np.int32).reshape(n),
        "max_depth_m": np.array(max_depth_m, dtype=np.float32),
        "meta": np.array(json.dumps({"format": FORMAT, **meta}, sort_keys=True, default=str)),
    }
    _check_arrays(arrays, str(path))
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(p, "wb") as fh, zipfile.ZipFile(fh, "w", compression=zipfile.ZIP_DEFLATED,
                                                      compresslevel=9) as zf:
        for key in sorted(arrays):
            buf = io.BytesIO()
            arr = np.asarray(arrays[key])  # not ascontiguousarray: it would turn 0-d scalars into 1-d
            np.lib.format.write_array(buf, arr if arr.flags.c_contiguous else arr.copy(), allow_pickle=False)
            info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))  # fixed: same seed, same bytes
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, buf.getvalue(), compresslevel=9)
    return p


def _check_arrays(a: dict[str, np.ndarray], source: str) -> None:
    seg = a["seg"]
    if seg.ndim != 3:
        raise ValueError(f"{source}: seg must be (N, H, W), got {seg.shape}")
    n, h, w = seg.shape
    want = {"depth_u8": (n, h, w), "rgb": (n, h, w, 3), "bounding_box": (n, 4), "target_id": (n,)}
    for key, shape in want.items():
        if tuple(a[key].shape) != shape:
            raise ValueError(f"{source}: {key} must have shape {shape}, got {tuple(a[key].shape)}")
    if n < 1:
        raise ValueError(f"{source}: the sample has no frames")


def load_sample(path: str | os.PathLike[str] | None = None) -> FrameSample:
    """Read a recorded sample.

    Args:
        path: the ``.npz`` (default: the shipped one, ``default_sample()``).

    Returns:
        The FrameSample (depth dequantised to metres).

    Raises:
        FileNotFoundError: no such file (the message names the command that records it).
        ValueError: a git-LFS pointer, or not a sample file.
    """
    p = Path(path) if path is not None else default_sample()
    hint = regenerate_command("sample", path=p)
    check_not_pointer(p, "a frame sample", hint)
    if not p.is_file():
        raise FileNotFoundError(f"frame sample not found: {p}; record it with `{hint}`")
    new_hint = regenerate_command("sample", path=p.with_name("sample.npz")).replace(" --force", "")
    if not zipfile.is_zipfile(p):  # else numpy would suggest unpickling it
        raise ValueError(f"{p} is not an .npz archive (a frame sample is one); record a sample with `{new_hint}`")
    try:
        with np.load(p, allow_pickle=False) as z:
            a = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{p} is not a readable .npz sample ({exc}); record a sample with `{new_hint}`") from None
    missing = {"depth_u8", "rgb", "seg", "bounding_box", "target_id", "max_depth_m", "meta"} - set(a)
    if missing:
        raise ValueError(f"{p} is not a detection sample: missing {sorted(missing)}; re-record with `{hint}`")
    _check_arrays(a, str(p))
    max_depth = float(a["max_depth_m"])
    return FrameSample(depth_m=dequantize_depth(a["depth_u8"], max_depth), rgb=a["rgb"], seg=a["seg"],
                       boxes=a["bounding_box"], target_ids=a["target_id"], meta=json.loads(str(a["meta"])))


def record_sample(out: str | os.PathLike[str], *, frames: int = DEFAULT_FRAMES, seed: int = DEFAULT_SEED,
                  policy: str = "servo") -> Path:
    """Fly the simulator and record ``frames`` observations (the newest frame of each).

    Args:
        out: destination ``.npz``.
        frames: how many frames.
        seed: ``env.reset`` seed (episodes after the first use seed + 1, seed + 2...).
        policy: ``"servo"`` (keeps the target in view) or ``"random"``.

    Returns:
        The written path.
    """
    if not isinstance(frames, int) or frames < 1:
        raise ValueError(f"frames must be an integer >= 1, got {frames!r}")
    if policy not in ("servo", "random"):
        raise ValueError(f"policy must be 'servo' or 'random', got {policy!r}")
    # The simulator is optional (the [sim] extra); import it only here.

    config = EnvConfig()
    env = TrackingEnv(obs_mode="full", config=config)
    act = make_policy(policy, seed=seed, env=env)
    depth: list[np.ndarray] = []
    rgb: list[np.ndarray] = []
    seg: list[np.ndarray] = []
    boxes: list[np.ndarray] = []
    ids: list[int] = []

    def record(step: EpisodeStep) -> bool:
        depth.append(step.obs["depth_frames"][-1])
        rgb.append(step.obs["rgb_frames"][-1])
        seg.append(step.obs["seg_frames"][-1])
        boxes.append(step.obs["bounding_box"])
        ids.append(env.target_id)
        return len(seg) >= frames

    episode = 0
    try:
        while True:
            rec = run_episode(env, act, seed + episode, on_step=record)
            if len(seg) >= frames:
                episode += int(rec["ended"])  # an episode that ended on the last frame: the next one was begun
                break
            episode += 1
    finally:
        env.close()
    cfg_dict: Any = config.to_dict() if hasattr(config, "to_dict") else repr(config)
    lib_versions = {k: v for k, v in versions().items() if k in ("numpy", "pybullet", "gymnasium")}
    meta = {"seed": seed, "frames": frames, "policy": policy, "episodes": episode + 1, "env_config": cfg_dict,
            "obs_mode": "full", "versions": lib_versions,
            "command": f"ldvrl-bench dataset record --out {out} --frames {frames} --seed {seed} --policy {policy}"}
    return save_sample(out, depth_m=np.stack(depth), rgb=np.stack(rgb), seg=np.stack(seg), boxes=np.stack(boxes),
                       target_ids=np.array(ids), meta=meta, max_depth_m=float(getattr(config, "max_depth_m",
                                                                                      DEFAULT_MAX_DEPTH_M)))


def synthetic_sample(n: int = 8, seed: int = 0, width: int = 128, height: int = 72) -> FrameSample:
    """A simulator-free sample (a box-shaped target on a ground plane) for tests.

    Args:
        n: frames.
        seed: RNG seed.
        width: frame width.
        height: frame height.

    Returns:
        The FrameSample (target id 7, background ids 0 and 1).
    """
    rng = np.random.default_rng(seed)
    rows = np.arange(height, dtype=np.float32)[:, None]
    depth = np.broadcast_to(np.where(rows < height // 2, 20.0, 60.0 / (np.maximum(rows - height // 2, 0) + 3)),
                            (n, height, width)).astype(np.float32).copy()
    rgb = np.zeros((n, height, width, 3), dtype=np.uint8)
    rgb[:, : height // 2] = (135, 180, 235)
    rgb[:, height // 2:] = (90, 140, 70)
    seg = np.zeros((n, height, width), dtype=np.int32)
    seg[:, height // 2:] = 1
    boxes = np.full((n, 4), -1.0, dtype=np.float32)
    for i in range(n):
        bw, bh = int(rng.integers(6, 24)), int(rng.integers(8, 30))
        x1, y1 = int(rng.integers(0, width - bw)), int(rng.integers(0, height - bh))
        seg[i, y1:y1 + bh, x1:x1 + bw] = 7
        depth[i, y1:y1 + bh, x1:x1 + bw] = rng.uniform(4, 12)
        rgb[i, y1:y1 + bh, x1:x1 + bw] = (200, 40, 40)
        boxes[i] = (x1, y1, x1 + bw, y1 + bh)
    return FrameSample(depth, rgb, seg, boxes, np.full(n, 7, dtype=np.int32), {"synthetic": True, "seed": seed})
