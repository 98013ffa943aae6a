"""What decoding a YOLO network's outputs needs, whatever file it came from: heads, anchors, strides, size.

A darknet cfg is one source of this (``DarknetCfg.layout()``); a model exported by another tool (an
Ultralytics ONNX file, say) only has to describe its heads the same way, and the letterbox, decode and NMS
of ``ldvrl_runtime.detectors.yolo.YoloDetector`` apply unchanged. numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: The darknet YOLOv4 heads downsample by 32 at most, so their input size must be a multiple of 32.
SIZE_MULTIPLE = 32


@dataclass(frozen=True)
class AnchorHead:
    """One anchor-based output head.

    Attributes:
        anchors: (A, 2) float32 anchor (width, height) in network-input pixels (already masked).
        classes: number of classes.
        scale_x_y: YOLOv4's grid-sensitivity factor (1.0 = YOLOv3 decoding).
        stride: network-input pixels per grid cell (8, 16, 32...).
    """

    anchors: np.ndarray = field(repr=False)
    classes: int
    scale_x_y: float
    stride: int

    @property
    def n_anchors(self) -> int:
        return int(self.anchors.shape[0])

    @property
    def channels(self) -> int:
        """Channels of this head's raw output: ``A * (5 + classes)``."""
        return self.n_anchors * (5 + self.classes)


def check_net_size(width: int, height: int, multiple: int = SIZE_MULTIPLE) -> None:
    """Raise ValueError unless ``width`` x ``height`` is a valid YOLO input size (a multiple of ``multiple``).

    Args:
        width: network input width in pixels.
        height: network input height in pixels.
        multiple: the network's largest stride (32 for YOLOv4).
    """
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < multiple:
            raise ValueError(f"network {name} must be an integer >= {multiple}, got {v!r}")
        if v % multiple:
            lo, hi = (v // multiple) * multiple, (v // multiple + 1) * multiple
            raise ValueError(f"network {name} {v} is not a multiple of {multiple} (YOLO downsamples by "
                             f"{multiple}); use {lo} or {hi}")


def parse_size(text: str) -> tuple[int, int]:
    """``"128x96"`` -> (128, 96), validated with ``check_net_size``.

    Args:
        text: ``WIDTHxHEIGHT``.

    Returns:
        (width, height).
    """
    parts = text.lower().replace("*", "x").split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise ValueError(f"size must look like WIDTHxHEIGHT (e.g. 128x96), got {text!r}")
    w, h = int(parts[0]), int(parts[1])
    check_net_size(w, h)
    return w, h


@dataclass(frozen=True)
class YoloLayout:
    """A YOLO network as its decoder sees it.

    Attributes:
        heads: the output heads, in the order the backend returns their raw tensors.
        channels: input channels: 1 (a depth network) or 3 (RGB).
        default_size: the input (width, height) used when a detector is not given one.
        source: where the layout came from, for messages and result files.
    """

    heads: tuple[AnchorHead, ...]
    channels: int
    default_size: tuple[int, int]
    source: str = "<layout>"

    def __post_init__(self) -> None:
        if not self.heads:
            raise ValueError(f"{self.source}: a YOLO layout needs at least one head")
        classes = {h.classes for h in self.heads}
        if len(classes) != 1:
            raise ValueError(f"{self.source}: heads disagree on classes: {sorted(classes)}")
        for h in self.heads:
            if h.anchors.ndim != 2 or h.anchors.shape[1] != 2 or h.n_anchors < 1:
                raise ValueError(f"{self.source}: anchors must be (A, 2) with A >= 1, got {h.anchors.shape}")
            if h.stride < 1 or h.classes < 1:
                raise ValueError(f"{self.source}: head stride and classes must be >= 1, got stride {h.stride}, "
                                 f"classes {h.classes}")
        if self.channels not in (1, 3):
            raise ValueError(f"{self.source}: a YOLO detector needs a 1-channel (depth) or 3-channel (RGB) "
                             f"network, got {self.channels}")
        self.check_size(*self.default_size)

    @classmethod
    def from_anchors(cls, anchors: list[list[tuple[float, float]]], strides: list[int], classes: int,
                     channels: int, default_size: tuple[int, int], scale_x_y: list[float] | None = None,
                     source: str = "<anchors>") -> YoloLayout:
        """A layout from plain lists (one entry per head), the way a non-darknet model describes itself.

        Args:
            anchors: per head, its anchors as (width, height) in network pixels.
            strides: per head, its stride.
            classes: class count.
            channels: 1 (depth) or 3 (RGB).
            default_size: (width, height).
            scale_x_y: per head, the grid-sensitivity factor (default 1.0 each).
            source: description for messages.
        """
        if len(anchors) != len(strides) or (scale_x_y is not None and len(scale_x_y) != len(strides)):
            raise ValueError(f"{source}: anchors, strides and scale_x_y need one entry per head")
        scales = scale_x_y or [1.0] * len(strides)
        heads = tuple(AnchorHead(np.asarray(a, dtype=np.float32).reshape(-1, 2), int(classes), float(s), int(st))
                      for a, st, s in zip(anchors, strides, scales, strict=True))
        return cls(heads, int(channels), (int(default_size[0]), int(default_size[1])), source)

    @property
    def classes(self) -> int:
        return self.heads[0].classes

    @property
    def max_stride(self) -> int:
        return max(h.stride for h in self.heads)

    def check_size(self, width: int, height: int) -> None:
        """Raise ValueError unless the network accepts a ``width`` x ``height`` input."""
        check_net_size(width, height, self.max_stride)
