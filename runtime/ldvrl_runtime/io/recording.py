"""Recorded episodes: the file format (writer and reader) and the source that replays it.

A recording holds, for every decision a policy took in the simulator, the full observation it saw
(all ``n_frames`` depth frames), the box, the action it took (and its Q-values when it was a DQN),
and per episode the env seed and outcome. Replaying it through the tracker is the onboard test that
needs no simulator: the runtime's actions are compared with the recorded ones.

File: one ``.npz`` (read with ``allow_pickle=False``: no object arrays, nothing executes on load):

* ``header``: uint8 array of UTF-8 JSON: ``format`` (:data:`RECORDING_FORMAT`), ``frame_spec``,
  ``depth_encoding``, ``frame_interval_s``, ``action_duration_s``, ``recorder`` (policy and model
  sha256), ``episodes`` (one object per episode: ``env_seed``, ``outcome``, ``success``, ``length``,
  ``return``), ``provenance``.
* ``depth_codes``: uint8 (N, n_frames, H, W): depth as the runtime's uint8 codes over
  [0, max_depth_m] (:func:`ldvrl_runtime.frames.quantize_depth`). Why codes and not float16: half the
  bytes, they are exactly what the replay buffer trains the network on, and the error (at most
  ``max_depth_m / 510`` = 0.04 m at 20 m) is below the depth camera's own noise; float16 would be
  finer (0.016 m at 20 m) for twice the size, which the agreement figures do not need.
* ``boxes``: float32 (N, 4), pixel-edge box of the newest frame (-1 = not visible).
* ``target_mask``: uint8 (N, H, W), the target's pixels in the newest frame (1) - the segmentation
  the ``seg`` detector reads on replay (target id 1).
* ``actions``: int16 (N,); ``episode``: int32 (N,); ``step``: int32 (N,);
  optional ``q_values`` float32 (N, n_actions) and ``rgb`` uint8 (N, n_frames, H, W, 3).

Rows of one episode are contiguous and in step order; files are written atomically.
"""

from __future__ import annotations

import json
import os
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ldvrl_runtime.configs import config_from_dict
from ldvrl_runtime.fileio import atomic_open, json_default
from ldvrl_runtime.frames import FrameSpec, dequantize_depth
from ldvrl_runtime.io.base import EpisodeEnd, EpisodeStart, Event, Frame

RECORDING_FORMAT = "ldvrl-bench episodes v1"
DEPTH_ENCODING = "uint8 codes over [0, max_depth_m] (ldvrl_runtime.frames.quantize_depth)"
#: Segmentation id of the target in a replayed ``target_mask``.
REPLAY_TARGET_ID = 1
REQUIRED = ("depth_codes", "boxes", "target_mask", "actions", "episode", "step")
OPTIONAL = ("q_values", "rgb")
HEADER_KEYS = ("format", "frame_spec", "depth_encoding", "frame_interval_s", "action_duration_s", "episodes")


@dataclass
class Recording:
    """A loaded recording: its header and its arrays (see the module docstring)."""

    path: Path
    header: dict[str, Any]
    arrays: dict[str, np.ndarray]
    spec: FrameSpec

    def __len__(self) -> int:
        return int(self.arrays["actions"].shape[0])

    @property
    def episodes(self) -> list[dict[str, Any]]:
        return list(self.header["episodes"])

    def rows(self, episode: int) -> np.ndarray:
        """Row indices of ``episode``, in step order."""
        return np.flatnonzero(self.arrays["episode"] == episode)


def _check_arrays(arrays: dict[str, np.ndarray], spec: FrameSpec, n_episodes: int, where: str) -> None:
    missing = [k for k in REQUIRED if k not in arrays]
    if missing:
        raise ValueError(f"{where}: missing arrays {missing} (a recording has {list(REQUIRED)})")
    unknown = sorted(set(arrays) - set(REQUIRED) - set(OPTIONAL) - {"header"})
    if unknown:
        raise ValueError(f"{where}: unknown arrays {unknown}; valid: {list(REQUIRED + OPTIONAL)}")
    n = arrays["actions"].shape[0]
    hw = (spec.height, spec.width)
    want: dict[str, tuple[tuple[int, ...], str]] = {
        "depth_codes": ((n, spec.n_frames, *hw), "uint8"), "boxes": ((n, 4), "float32"),
        "target_mask": ((n, *hw), "uint8"), "actions": ((n,), "int16"), "episode": ((n,), "int32"),
        "step": ((n,), "int32"), "rgb": ((n, spec.n_frames, *hw, 3), "uint8")}
    for key, (shape, dtype) in want.items():
        if key in arrays and (arrays[key].shape != shape or arrays[key].dtype != np.dtype(dtype)):
            raise ValueError(f"{where}: {key} is {arrays[key].dtype} {arrays[key].shape}, expected {dtype} {shape}")
    if "q_values" in arrays:
        q = arrays["q_values"]
        if q.dtype != np.float32 or q.ndim != 2 or q.shape[0] != n:
            raise ValueError(f"{where}: q_values is {q.dtype} {q.shape}, expected float32 ({n}, n_actions)")
    ep = arrays["episode"]
    if n and (np.any(np.diff(ep) < 0) or ep[0] < 0 or ep[-1] >= n_episodes):
        raise ValueError(f"{where}: episode ids must be sorted and in [0, {n_episodes}) (one header entry each)")


def write_recording(path: str | os.PathLike[str], header: dict[str, Any], arrays: dict[str, np.ndarray]) -> Path:
    """Write a recording atomically (validated first: a bad recording is never written).

    Args:
        path: the ``.npz`` to write.
        header: the JSON header; ``format`` and ``depth_encoding`` are filled in.
        arrays: the arrays of the module docstring.

    Returns:
        The path.
    """
    p = Path(path)
    head = {"format": RECORDING_FORMAT, "depth_encoding": DEPTH_ENCODING, **header}
    missing = [k for k in HEADER_KEYS if k not in head]
    if missing:
        raise ValueError(f"recording header lacks {missing}")
    spec = config_from_dict(FrameSpec, head["frame_spec"], what="recording frame_spec")
    _check_arrays(arrays, spec, len(head["episodes"]), str(p))
    blob = np.frombuffer(json.dumps(head, default=json_default).encode("utf-8"), dtype=np.uint8)
    with atomic_open(p, "wb") as fh:
        np.savez_compressed(fh, header=blob, **arrays)  # type: ignore[arg-type]
    return p


def read_recording(path: str | os.PathLike[str]) -> Recording:
    """Load and validate a recording (ValueError naming the file and the problem)."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"recording not found: {p}; record one with "
                         f"`ldvrl-bench dataset episodes --model servo --episodes 2 --out {p}`")
    try:
        with np.load(p, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        raise ValueError(f"{p} is not a readable .npz recording ({exc})") from None
    if "header" not in arrays:
        raise ValueError(f"{p} has no 'header': not a recording written by `ldvrl-bench dataset episodes`")
    try:
        header = json.loads(arrays.pop("header").tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{p}: header is not valid JSON ({exc})") from None
    if not isinstance(header, dict) or header.get("format") != RECORDING_FORMAT:
        got = header.get("format") if isinstance(header, dict) else header
        raise ValueError(f"{p}: format is {got!r}, this runtime reads {RECORDING_FORMAT!r}")
    missing = [k for k in HEADER_KEYS if k not in header]
    if missing:
        raise ValueError(f"{p}: header lacks {missing}")
    spec = config_from_dict(FrameSpec, header["frame_spec"], what=f"{p} frame_spec")
    _check_arrays(arrays, spec, len(header["episodes"]), str(p))
    return Recording(p, header, arrays, spec)


class RecordedSource:
    """Replays a recording as source events: each recorded decision becomes its ``n_frames`` frames.

    Frame timestamps follow the simulator's clock: within a decision the frames are
    ``frame_interval_s`` apart and the last one ends the action (``action_duration_s`` per decision).
    The newest frame of each decision carries the target mask as segmentation (id
    :data:`REPLAY_TARGET_ID`), RGB when recorded, and the recorded action.

    Args:
        path: the recording.
        episodes: replay only the first this many episodes (None: all).
    """

    def __init__(self, path: str | os.PathLike[str], episodes: int | None = None) -> None:
        self.recording = read_recording(path)
        n = len(self.recording.episodes)
        if episodes is not None and not 1 <= episodes <= n:
            raise ValueError(f"--episodes {episodes}: {self.recording.path} holds {n} episode(s)")
        self.n_episodes = n if episodes is None else episodes

    def describe(self) -> dict[str, Any]:
        rec = self.recording
        return {"name": "recording", "path": str(rec.path), "episodes": self.n_episodes,
                "recorder": rec.header.get("recorder"), "frame_spec": rec.spec.to_dict()}

    def __iter__(self) -> Iterator[Event]:
        rec = self.recording
        a, spec, head = rec.arrays, rec.spec, rec.header
        dt, period = float(head["action_duration_s"]), float(head["frame_interval_s"])
        n = spec.n_frames
        for e in range(self.n_episodes):
            info = rec.episodes[e]
            yield EpisodeStart(e, env_seed=info.get("env_seed"), target_id=REPLAY_TARGET_ID, frame_period_s=period,
                               info={"recorded_outcome": info.get("outcome")})
            rows = rec.rows(e)
            for r in rows:
                step = int(a["step"][r])
                depth = dequantize_depth(a["depth_codes"][r], spec.max_depth_m)
                rgb = a["rgb"][r] if "rgb" in a else None
                for j in range(n):
                    t = (step + 1) * dt - (n - 1 - j) * period
                    last = j == n - 1
                    yield Frame(timestamp_s=round(t, 9), depth_m=depth[j], rgb=None if rgb is None else rgb[j],
                                seg=a["target_mask"][r].astype(np.int32) if last else None, decide=last,
                                recorded_action=int(a["actions"][r]) if last else None)
            yield EpisodeEnd(e, outcome=info.get("outcome"), success=info.get("success"), length=len(rows),
                             info={"recorded": True})
