"""Video files, image folders and OpenCV cameras as tracker sources (OpenCV only; rules in ``io/sensor.py``).

* :class:`VideoFileSource`: any file OpenCV's FFmpeg backend decodes (.mp4, .avi, .mkv...): RGB frames,
  timed by the container's timestamps (``CAP_PROP_POS_MSEC`` after each read; where it does not advance,
  the previous time plus 1 / fps), one episode.
* :class:`ImageFolderSource`: a folder of images, in natural name order (frame2 before frame10), one
  image per tracker frame (images carry no clock: image i is at i x frame period), one episode. The
  first image fixes the kind: 16-bit single channel = depth in millimetres (16UC1: a depth camera's
  PNGs), 32-bit float single channel = depth in metres (32FC1 TIFF), 8-bit colour = RGB (BGR on disk;
  alpha is dropped). Every other image must be the same kind.
* :class:`OpenCVCamera`: ``camera:N``, OpenCV ``VideoCapture(N)``, RGB, timed by the monotonic clock at
  each read; the :class:`~ldvrl_runtime.io.sensor.CameraAdapter` that :class:`CameraSource` flies.

All of these give RGB or depth, never a segmentation image, so they need a YOLO detector
(``--detector yolov4-tiny``) and a model for the kind of image they give.
"""

from __future__ import annotations

import contextlib
import os
import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ldvrl_runtime.frames import FrameSpec
from ldvrl_runtime.io.base import EpisodeStart, Event
from ldvrl_runtime.io.sensor import (
    CameraSource,
    FrameSchedule,
    SensorFrame,
    StreamStats,
    decode_depth,
    depth_holes,
    episode_events,
    fit_to_spec,
)

VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".exr")


@contextlib.contextmanager
def _quiet_native_stderr() -> Iterator[None]:
    """Silence what FFmpeg / V4L2 print on the process's stderr while OpenCV probes a file or device
    (their warnings would follow our one-line error); Python's own stderr is untouched."""
    try:
        saved = os.dup(2)
    except OSError:  # no fd 2 (embedded interpreters): nothing to silence
        yield
        return
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _bgr_to_rgb(bgr: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(bgr[..., 2::-1])


class VideoFileSource:
    """A video file as one episode of RGB frames (module docstring).

    Args:
        path: the video file.
        spec: the policy's frame spec (frames are centre-cropped and resized to it).
        schedule: frame / decision timing (a 30 fps video keeps every third frame).

    Raises:
        ValueError: the file is missing, or OpenCV cannot open it or decode its first frame.
    """

    channels = ("rgb",)

    def __init__(self, path: str | os.PathLike[str], spec: FrameSpec, *, schedule: FrameSchedule | None = None) -> None:
        self.path, self.spec = Path(path), spec
        self.schedule = schedule or FrameSchedule()
        self.stats = StreamStats()
        if not self.path.is_file():
            raise ValueError(f"video file not found: {self.path}")
        with _quiet_native_stderr():
            cap = cv2.VideoCapture(str(self.path))
            ok = cap.isOpened() and cap.read()[0]
        self.fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0) if ok else 0.0
        cap.release()
        if not ok:
            raise ValueError(f"{self.path} is not a readable video (OpenCV decodes no frame of it); valid: a file "
                             f"OpenCV's FFmpeg backend reads ({', '.join(VIDEO_SUFFIXES)})")

    def describe(self) -> dict[str, Any]:
        return {"name": "video", "path": str(self.path), "fps": self.fps, "channels": list(self.channels),
                **self.stats.as_dict()}

    def _frames(self, cap: Any) -> Iterator[SensorFrame]:
        step = 1.0 / self.fps if self.fps > 0 else self.schedule.frame_period_s
        last: float | None = None
        while True:
            ok, bgr = cap.read()
            if not ok:
                return
            ms = cap.get(cv2.CAP_PROP_POS_MSEC)
            t = ms / 1000.0 if np.isfinite(ms) and ms >= 0 else -1.0
            if last is not None and t <= last:  # a container without usable timestamps
                t = last + step
            last = max(t, 0.0)
            yield SensorFrame(last, rgb=_bgr_to_rgb(fit_to_spec(bgr, self.spec, "rgb")))

    def __iter__(self) -> Iterator[Event]:
        with _quiet_native_stderr():
            cap = cv2.VideoCapture(str(self.path))
        start = EpisodeStart(0, frame_period_s=self.schedule.frame_period_s, info={"video": str(self.path)})
        try:
            yield from episode_events(start, self._frames(cap), self.spec, self.schedule, self.stats)
        finally:
            cap.release()


def _natural_key(p: Path) -> list[Any]:
    return [int(s) if s.isdigit() else s.lower() for s in re.split(r"(\d+)", p.name)]


def read_image(path: Path, max_depth_m: float) -> tuple[str, SensorFrame]:
    """(kind, the image as a SensorFrame at time 0) of one image file (module docstring's kinds).

    Raises:
        ValueError: unreadable, or a pixel layout that is neither depth nor colour.
    """
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"{path} cannot be read as an image")
    depth_encoding = {np.dtype(np.uint16): "16UC1", np.dtype(np.float32): "32FC1"}.get(img.dtype)
    if img.ndim == 2 and depth_encoding is not None:
        return "depth", SensorFrame(0.0, depth_m=decode_depth(img, depth_encoding, max_depth_m),
                                    holes=depth_holes(img, depth_encoding))
    if img.ndim == 3 and img.dtype == np.uint8 and img.shape[2] in (3, 4):
        return "rgb", SensorFrame(0.0, rgb=_bgr_to_rgb(img))
    layout = f"{img.dtype} with {1 if img.ndim == 2 else img.shape[2]} channel(s)"
    raise ValueError(f"{path} is {layout}; valid: 16-bit single channel (depth, mm), 32-bit float single channel "
                     f"(depth, m), 8-bit colour (RGB)")


class ImageFolderSource:
    """A folder of images as one episode (module docstring).

    Raises:
        ValueError: not a folder, no image in it, or its first image is not a valid kind.
    """

    def __init__(self, folder: str | os.PathLike[str], spec: FrameSpec, *,
                 schedule: FrameSchedule | None = None) -> None:
        self.folder, self.spec = Path(folder), spec
        self.schedule = schedule or FrameSchedule()
        self.stats = StreamStats()
        if not self.folder.is_dir():
            raise ValueError(f"image folder not found: {self.folder}")
        self.files = sorted((p for p in self.folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES),
                            key=_natural_key)
        if not self.files:
            raise ValueError(f"{self.folder} has no images ({', '.join(IMAGE_SUFFIXES)}) and is not a ROS 2 bag "
                             f"(no metadata.yaml)")
        self.kind = read_image(self.files[0], spec.max_depth_m)[0]
        self.channels = (self.kind,)

    def describe(self) -> dict[str, Any]:
        return {"name": "images", "path": str(self.folder), "images": len(self.files), "channels": [self.kind],
                **self.stats.as_dict()}

    def _frames(self) -> Iterator[SensorFrame]:
        period = self.schedule.frame_period_s
        for i, f in enumerate(self.files):
            kind, sf = read_image(f, self.spec.max_depth_m)
            if kind != self.kind:
                raise ValueError(f"{f} is a {kind} image, but {self.files[0].name} made {self.folder} a folder of "
                                 f"{self.kind} images (one kind per folder)")
            sf.timestamp_s = i * period
            yield sf

    def __iter__(self) -> Iterator[Event]:
        start = EpisodeStart(0, frame_period_s=self.schedule.frame_period_s, info={"images": str(self.folder)})
        yield from episode_events(start, self._frames(), self.spec, self.schedule, self.stats)


class OpenCVCamera:
    """``camera:N``: OpenCV ``VideoCapture(N)`` as a :class:`~ldvrl_runtime.io.sensor.CameraAdapter` (RGB).

    Raises:
        ValueError: the device does not open or gives no first frame.
    """

    def __init__(self, index: int) -> None:
        self.index = index
        with _quiet_native_stderr():
            self.cap = cv2.VideoCapture(index)
            ok = self.cap.isOpened() and self.cap.read()[0]
        if not ok:
            self.cap.release()
            raise ValueError(f"camera:{index} does not open (OpenCV VideoCapture({index}) gives no frame): no such "
                             f"device, or it is busy or not permitted (/dev/video{index} on Linux)")

    def read(self) -> SensorFrame | None:
        ok, bgr = self.cap.read()
        return SensorFrame(time.monotonic(), rgb=_bgr_to_rgb(bgr)) if ok else None

    def close(self) -> None:
        self.cap.release()

    def describe(self) -> dict[str, Any]:
        return {"camera": f"opencv:{self.index}", "fps": float(self.cap.get(cv2.CAP_PROP_FPS) or 0.0)}


def parse_camera(source: str) -> int:
    """The device index of ``camera:N`` (ValueError naming the bad text otherwise)."""
    text = source.partition(":")[2]
    if not text.isdigit():
        raise ValueError(f"{source!r}: a camera is camera:N with N a device index >= 0, e.g. camera:0")
    return int(text)


def open_camera(source: str, spec: FrameSpec, *, schedule: FrameSchedule | None = None,
                max_frames: int | None = None) -> CameraSource:
    """``camera:N`` as a :class:`CameraSource` (RGB)."""
    return CameraSource(OpenCVCamera(parse_camera(source)), spec, ("rgb",), schedule=schedule, max_frames=max_frames)
