"""THE rules every real sensor source shares: image encodings, fitting to the frame spec, time, decisions.

Bags (:mod:`ldvrl_runtime.io.rosbag`), video files, image folders and cameras
(:mod:`ldvrl_runtime.io.video`) turn whatever they read into :class:`SensorFrame` s (native resolution,
depth in metres, RGB as RGB, the source's own clock), and :func:`episode_events` makes tracker events of
them with the three rules below, so that every source fits, times and decides the same way.

**Encodings** (ROS ``sensor_msgs/Image`` names, REP 117 / REP 118):

* ``16UC1``: depth in millimetres; 0 = no reading. ``32FC1``: depth in metres; NaN = no reading,
  -inf = too close, +inf = beyond range.
* **No reading becomes 0 m** (16UC1 zero stays 0; NaN and -inf become 0), +inf becomes ``max_depth_m``.
  Why 0 and not NaN: a stereo camera streams 0 for "no disparity", and the generalisation suite's
  stereo condition (``StereoDepthNoise``, docs/generalisation.md "why holes read 0") feeds the policy
  exactly that, so 0 is the reading whose effect on the policy is measured; it is also the cautious one
  ("something touches the camera"), where the tracker's NaN repair would say "far, free space". A NaN
  hole would also hand a 26%-holes frame to the tracker's rejection rule and hover a vehicle whose
  camera sees a textureless wall; a 0 hole flies it with the policy's measured behaviour.
  The fraction of hole pixels is counted in each source's ``describe()`` (``hole_fraction``, over the
  pixels it decodes: a bag fits each image first, both rules being per pixel, and decodes the kept ones).
* ``rgb8`` and ``bgr8``: colour (bgr8 is reordered to RGB). ``mono16``: a segmentation id image
  (the bags ``ldvrl-bench dataset bag`` writes from the simulator). Anything else is refused by name.

**Fitting to the FrameSpec** (:func:`fit_to_spec`): centre-crop to the spec's aspect ratio, then resize
to (width, height): RGB with ``INTER_AREA`` (the mean of the pixels each output pixel covers), depth and
segmentation by nearest pixel, the one under each output pixel's centre (source index
``floor((i + 0.5) * scale)``), so no depth is invented at an object's edge by averaging a near and a far
one. Worked example, 640 x 480 to 128 x 72 (16:9): the crop keeps all 640 columns and
``round(640 * 72 / 128) = 360`` rows, rows ``(480 - 360) // 2 = 60`` .. 419 (60..420 as a slice); each
output pixel then covers 5 x 5 source pixels (640 / 128 = 360 / 72 = 5): RGB is their mean, depth is the
pixel at offset (2, 2) of the block, i.e. output (r, c) = cropped (5r + 2, 5c + 2) = source (60 + 5r + 2, 5c + 2).

**Time and decisions** (:class:`FrameSchedule`): timestamps become seconds since the episode's first frame.
The tracker's frames are ``frame_period_s`` apart (0.1 s), so a faster camera is subsampled on that grid:
frame time t lies in slot ``floor(t / period + 0.25)``, and the first frame of each new slot is kept (a 30 Hz
camera keeps frames 0, 3, 6, ...; a 10 Hz stream with up to 25 ms of jitter keeps every frame). A command
is due every ``action_duration_s / frame_period_s`` slots (0.5 / 0.1 = 5): at the first kept frame of slot
4, 9, 14, ... (the fifth, tenth... frame of a 10 Hz stream: the simulator's decision frames), or at the
next kept frame when that slot's frame is missing, never twice for one period.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import cv2
import numpy as np

from ldvrl_runtime.frames import FrameSpec
from ldvrl_runtime.io.base import EpisodeEnd, EpisodeStart, Event, Frame

#: Encoding -> frame kind, for every encoding a source accepts.
ENCODINGS: dict[str, str] = {"16UC1": "depth", "32FC1": "depth", "rgb8": "rgb", "bgr8": "rgb",
                             "mono16": "segmentation"}
#: numpy dtype and channels of each encoding's pixels.
ENCODING_LAYOUT: dict[str, tuple[str, int]] = {"16UC1": ("uint16", 1), "32FC1": ("float32", 1), "rgb8": ("uint8", 3),
                                               "bgr8": ("uint8", 3), "mono16": ("uint16", 1)}
#: The paper's timing (EnvConfig's defaults): a frame every 0.1 s, a decision every 0.5 s.
DEFAULT_FRAME_PERIOD_S = 0.1
DEFAULT_ACTION_DURATION_S = 0.5
#: A frame up to this fraction of a period early still counts for its grid slot (jitter).
SLOT_TOLERANCE = 0.25


def valid_encodings() -> str:
    """The accepted encodings with their kinds, for error messages."""
    return ", ".join(f"{e} ({k})" for e, k in ENCODINGS.items())


def encoding_kind(encoding: str, where: str = "image") -> str:
    """The frame kind of ``encoding`` ("depth", "rgb", "segmentation"); ValueError naming it otherwise."""
    kind = ENCODINGS.get(encoding)
    if kind is None:
        raise ValueError(f"{where} has encoding {encoding!r}; valid: {valid_encodings()}")
    return kind


def image_from_buffer(data: bytes | np.ndarray, height: int, width: int, step: int, encoding: str,
                      is_bigendian: bool = False, where: str = "image") -> np.ndarray:
    """The pixels of a ``sensor_msgs/Image`` payload as an (H, W) or (H, W, 3) array (rows may be padded).

    Raises:
        ValueError: unknown encoding, or a payload too short for ``height`` rows of ``step`` bytes.
    """
    encoding_kind(encoding, where)
    dtype_name, channels = ENCODING_LAYOUT[encoding]
    dtype = np.dtype(dtype_name).newbyteorder(">" if is_bigendian else "<")
    buf = np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) else data.reshape(-1).view(np.uint8)
    row_bytes = width * channels * dtype.itemsize
    if height < 1 or width < 1 or step < row_bytes or buf.size < (height - 1) * step + row_bytes:
        raise ValueError(f"{where}: {buf.size} bytes cannot hold {height} x {width} {encoding} rows of step {step}")
    if buf.size < height * step:  # the last row's padding may be cut off
        buf = np.concatenate([buf, np.zeros(height * step - buf.size, np.uint8)])
    rows = buf[:height * step].reshape(height, step)[:, :row_bytes]
    img = np.ascontiguousarray(rows).view(dtype).reshape((height, width) if channels == 1 else (height, width, 3))
    return img.astype(dtype.newbyteorder("="), copy=False)


def decode_depth(pixels: np.ndarray, encoding: str, max_depth_m: float) -> np.ndarray:
    """Depth pixels of ``encoding`` -> float32 metres, no reading -> 0 m, beyond range -> ``max_depth_m``."""
    if encoding == "16UC1":
        return np.asarray(pixels, dtype=np.float32) * np.float32(0.001)  # 0 mm (no reading) stays 0 m
    if encoding == "32FC1":
        d = np.array(pixels, dtype=np.float32)
        d[np.isnan(d) | (d == -np.inf)] = 0.0
        d[d == np.inf] = np.float32(max_depth_m)
        return d
    raise ValueError(f"depth encoding {encoding!r} is not one of 16UC1 (millimetres), 32FC1 (metres)")


def depth_holes(pixels: np.ndarray, encoding: str) -> int:
    """How many pixels of a depth image are "no reading" (0 in 16UC1; NaN or -inf in 32FC1)."""
    p = np.asarray(pixels)
    if encoding == "16UC1":
        return int(np.count_nonzero(p == 0))
    return int(np.count_nonzero(np.isnan(p) | (p == -np.inf)))


def decode_rgb(pixels: np.ndarray, encoding: str) -> np.ndarray:
    """Colour pixels of ``encoding`` (rgb8 / bgr8) -> (H, W, 3) uint8 RGB."""
    if encoding == "rgb8":
        return np.asarray(pixels, dtype=np.uint8)
    if encoding == "bgr8":
        return np.ascontiguousarray(np.asarray(pixels, dtype=np.uint8)[..., ::-1])
    raise ValueError(f"colour encoding {encoding!r} is not one of rgb8, bgr8")


def crop_box(height: int, width: int, spec: FrameSpec) -> tuple[int, int, int, int]:
    """(y0, y1, x0, x1): the centred crop of a ``height`` x ``width`` image with the spec's aspect ratio."""
    th, tw = spec.height, spec.width
    if width * th > height * tw:  # too wide: keep every row
        cw = max(1, min(width, round(height * tw / th)))
        x0 = (width - cw) // 2
        return 0, height, x0, x0 + cw
    ch = max(1, min(height, round(width * th / tw)))
    y0 = (height - ch) // 2
    return y0, y0 + ch, 0, width


def _nearest(img: np.ndarray, rows: int, cols: int) -> np.ndarray:
    h, w = img.shape[:2]
    ri = np.minimum(((np.arange(rows) + 0.5) * (h / rows)).astype(np.intp), h - 1)
    ci = np.minimum(((np.arange(cols) + 0.5) * (w / cols)).astype(np.intp), w - 1)
    return img[np.ix_(ri, ci)]


def fit_to_spec(img: np.ndarray, spec: FrameSpec, kind: str) -> np.ndarray:
    """THE resize/crop rule (module docstring): centre-crop to the aspect ratio, then resize to the spec.

    Args:
        img: (H, W) depth / segmentation, or (H, W, 3) RGB.
        spec: the policy's frame spec.
        kind: "depth", "segmentation" (nearest pixel) or "rgb" (INTER_AREA).

    Returns:
        The (spec.height, spec.width[, 3]) image (``img`` itself when it already has that size).
    """
    h, w = img.shape[:2]
    if (h, w) == (spec.height, spec.width):
        return img
    y0, y1, x0, x1 = crop_box(h, w, spec)
    crop = img[y0:y1, x0:x1]
    if kind == "rgb":
        return cv2.resize(np.ascontiguousarray(crop), (spec.width, spec.height), interpolation=cv2.INTER_AREA)
    return _nearest(crop, spec.height, spec.width)


class FrameSchedule:
    """Which frames the tracker sees and after which a command is due (module docstring, "Time and decisions").

    Args:
        frame_period_s: the tracker's frame period (the spec's 0.1 s).
        action_duration_s: time between decisions; a whole multiple of the frame period.
    """

    def __init__(self, frame_period_s: float = DEFAULT_FRAME_PERIOD_S,
                 action_duration_s: float = DEFAULT_ACTION_DURATION_S) -> None:
        if not (math.isfinite(frame_period_s) and frame_period_s > 0):
            raise ValueError(f"frame_period_s must be a positive number, got {frame_period_s!r}")
        ratio = action_duration_s / frame_period_s
        if not (math.isfinite(ratio) and ratio >= 1 - 1e-9 and abs(ratio - round(ratio)) < 1e-6):
            raise ValueError(f"action_duration_s ({action_duration_s!r}) must be a whole multiple (>= 1) of "
                             f"frame_period_s ({frame_period_s!r})")
        self.frame_period_s, self.action_duration_s = float(frame_period_s), float(action_duration_s)
        self.frames_per_decision = round(ratio)
        self.reset()

    def reset(self) -> None:
        """A new episode: the next frame offered is time 0."""
        self._t0: float | None = None
        self._last_slot = -1
        self._next_decide = self.frames_per_decision - 1

    def offer(self, timestamp_s: float) -> tuple[bool, bool, float]:
        """(keep, decide, seconds since the episode's first frame) for a frame at ``timestamp_s``.

        Frames out of order or in an already-kept slot are not kept (decide is then False).
        """
        if self._t0 is None:
            self._t0 = float(timestamp_s)
        t = float(timestamp_s) - self._t0
        slot = math.floor(t / self.frame_period_s + SLOT_TOLERANCE)
        if slot <= self._last_slot:
            return False, False, t
        self._last_slot = slot
        decide = slot >= self._next_decide
        if decide:
            k = self.frames_per_decision
            nxt = (slot // k) * k + (k - 1)
            self._next_decide = nxt if nxt > slot else nxt + k
        return True, decide, t


@dataclass
class SensorFrame:
    """One reading of a real sensor, before the shared rules: native size, the source's own clock.

    Attributes:
        timestamp_s: capture time in seconds (any origin; episodes count from their first frame).
        depth_m: (H, W) float32 metres, holes already 0 (:func:`decode_depth`).
        rgb: (H, W, 3) uint8 RGB.
        seg: (H, W) integer segmentation ids.
        recorded_action: the action a recording took at this frame (kept on decision frames only).
        holes: hole pixels of the raw depth image (for ``hole_fraction``).
    """

    timestamp_s: float
    depth_m: np.ndarray | None = None
    rgb: np.ndarray | None = None
    seg: np.ndarray | None = None
    recorded_action: int | None = None
    holes: int = 0


@dataclass
class StreamStats:
    """What a sensor source read, for its ``describe()``: frames read / kept, decisions, depth holes."""

    read: int = 0
    kept: int = 0
    decisions: int = 0
    hole_pixels: int = 0
    depth_pixels: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        frac = self.hole_pixels / self.depth_pixels if self.depth_pixels else None
        return {"frames_read": self.read, "frames_kept": self.kept, "decisions": self.decisions,
                "hole_fraction": frac, **self.extra}


def to_frame(sf: SensorFrame, spec: FrameSpec, t: float, decide: bool) -> Frame:
    """A :class:`SensorFrame` fitted to ``spec`` as a tracker :class:`Frame` at episode time ``t``."""
    return Frame(timestamp_s=round(t, 9),
                 depth_m=None if sf.depth_m is None else fit_to_spec(sf.depth_m, spec, "depth"),
                 rgb=None if sf.rgb is None else fit_to_spec(sf.rgb, spec, "rgb"),
                 seg=None if sf.seg is None else fit_to_spec(sf.seg, spec, "segmentation"),
                 decide=decide, recorded_action=sf.recorded_action if decide else None)


def episode_events(start: EpisodeStart, frames: Iterable[SensorFrame], spec: FrameSpec, schedule: FrameSchedule,
                   stats: StreamStats, end: dict[str, Any] | None = None) -> Iterator[Event]:
    """``start``, the kept frames of ``frames`` (fitted, timed, decisions marked), then the EpisodeEnd.

    Args:
        end: EpisodeEnd fields the source knows (outcome, success, info); ``length`` is the decisions yielded.
    """
    schedule.reset()
    yield start
    decisions = 0
    for sf in frames:
        stats.read += 1
        if sf.depth_m is not None:
            stats.hole_pixels += sf.holes
            stats.depth_pixels += int(sf.depth_m.size)
        keep, decide, t = schedule.offer(sf.timestamp_s)
        if not keep:
            continue
        stats.kept += 1
        decisions += decide
        yield to_frame(sf, spec, t, decide)
    stats.decisions += decisions
    e = dict(end or {})
    yield EpisodeEnd(start.episode, outcome=e.get("outcome"), success=e.get("success"), length=decisions,
                     info=dict(e.get("info") or {}))


@runtime_checkable
class CameraAdapter(Protocol):
    """THE adapter point for a live camera: implement these three and :class:`CameraSource` flies it.

    A depth camera (RealSense, OAK, ZED) gets an adapter of a dozen lines in the user's own code, so its
    SDK never becomes a dependency of the runtime. For example, with pyrealsense2::

        class RealSense:
            def __init__(self):
                self.pipe = rs.pipeline(); cfg = rs.config()
                cfg.enable_stream(rs.stream.depth, 640, 480, rs.format.z16, 30); self.pipe.start(cfg)
            def read(self):
                f = self.pipe.wait_for_frames().get_depth_frame()
                raw = np.asanyarray(f.get_data())              # uint16 millimetres (depth scale 0.001)
                return SensorFrame(f.get_timestamp() / 1000, depth_m=decode_depth(raw, "16UC1", 20.0),
                                   holes=depth_holes(raw, "16UC1"))
            def close(self): self.pipe.stop()
            def describe(self): return {"camera": "realsense"}

    ``read`` returns the next :class:`SensorFrame` (blocking until it arrives; native size, depth already in
    metres with :func:`decode_depth`'s hole rule, RGB as RGB), or None when the stream has ended.
    """

    def read(self) -> SensorFrame | None: ...

    def close(self) -> None: ...

    def describe(self) -> dict[str, Any]: ...


class CameraSource:
    """A live camera (any :class:`CameraAdapter`) as one open-ended episode of tracker frames.

    Args:
        adapter: the camera.
        spec: the policy's frame spec (frames are fitted to it).
        channels: the frame kinds the adapter delivers ("depth", "rgb").
        schedule: the frame / decision timing (default: 0.1 s frames, 0.5 s decisions).
        max_frames: stop after reading this many frames (None: until the adapter ends or Ctrl-C).
    """

    def __init__(self, adapter: CameraAdapter, spec: FrameSpec, channels: tuple[str, ...], *,
                 schedule: FrameSchedule | None = None, max_frames: int | None = None) -> None:
        self.adapter, self.spec, self.channels = adapter, spec, tuple(channels)
        self.schedule = schedule or FrameSchedule()
        self.max_frames = max_frames
        self.stats = StreamStats()

    def describe(self) -> dict[str, Any]:
        return {"name": "camera", "channels": list(self.channels), **self.adapter.describe(), **self.stats.as_dict()}

    def _frames(self) -> Iterator[SensorFrame]:
        n = 0
        while self.max_frames is None or n < self.max_frames:
            sf = self.adapter.read()
            if sf is None:
                return
            n += 1
            yield sf

    def __iter__(self) -> Iterator[Event]:
        start = EpisodeStart(0, frame_period_s=self.schedule.frame_period_s, info={"live": True})
        try:
            yield from episode_events(start, self._frames(), self.spec, self.schedule, self.stats)
        finally:
            self.adapter.close()


def check_channels(source_name: str, channels: tuple[str, ...], policy_kind: str, detector_name: str,
                   detector_kind: str) -> None:
    """Refuse, before any frame, a source that lacks the image the policy or the detector reads.

    Raises:
        ValueError: naming the source, what it has and what to use instead (``--detector yolov4-tiny``
            when the seg detector meets a source without segmentation).
    """
    have = ", ".join(channels) or "no images"
    if policy_kind not in channels:
        raise ValueError(f"the model reads {policy_kind} frames; {source_name} has {have}: use a model exported "
                         f"for {' or '.join(channels) or 'its images'} frames, or a source with {policy_kind}")
    if detector_kind not in channels:
        if detector_kind == "segmentation":
            raise ValueError(f"detector {detector_name!r} reads a segmentation image, which {source_name} does not "
                             f"have ({have}): only the simulator (and its bags from `ldvrl-bench dataset bag`) "
                             f"give one; use --detector yolov4-tiny")
        raise ValueError(f"detector {detector_name!r} reads {detector_kind} frames; {source_name} has {have}")
