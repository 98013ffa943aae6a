"""Pre- and post-processing shared by every YOLO backend (OpenCV DNN and ONNX Runtime).

A backend only has to describe its network as a ``YoloLayout`` (heads with anchors and strides, input
channels and size: no darknet cfg needed) and turn the network input blob into the raw outputs of the
head convolutions (NCHW, ``A * (5 + classes)`` channels each). Everything else is here, once:

1. **Letterbox** the frame into the network input: scale to fit (keeping the aspect ratio), centre,
   pad. A 128x72 frame in a 128x96 network is not scaled, only padded by 12 rows top and bottom.
2. **Normalise**: RGB uint8 -> [0, 1] (darknet's input); depth metres -> ``normalize_depth`` (the
   project's one depth normalisation, [0, 1] over ``max_depth_m``).
3. **Decode** each head as darknet/OpenCV do for YOLOv4: ``x = (col + (sigmoid(tx) - 0.5) * s + 0.5) /
   grid_w`` with ``s = scale_x_y``, ``w = exp(tw) * anchor_w / net_w``, objectness and class
   probabilities by sigmoid, score = objectness x class probability.
4. **Class filter and threshold**, **NMS** with ``cv2.dnn.NMSBoxes``, and the box **mapped back**
   to frame pixels (pixel-edge coordinates, clipped to the frame).
"""

from __future__ import annotations

from abc import abstractmethod
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from ldvrl_runtime.detectors.base import Detection, Detector, InputKind
from ldvrl_runtime.detectors.yolo_layout import AnchorHead, YoloLayout
from ldvrl_runtime.frames import DEFAULT_MAX_DEPTH_M, normalize_depth

#: Padding value of the letterbox, per input kind. RGB: darknet's grey (0.5). Depth: 1.0, i.e.
#: "max depth, nothing there", so the padding looks like empty sky rather than a wall at 10 m.
DEFAULT_PAD_VALUE = {InputKind.RGB: 0.5, InputKind.DEPTH: 1.0}
#: exp() argument cap in the box decode: untrained weights can emit huge tw/th; keep them finite.
_MAX_LOG_WH = 20.0


@dataclass(frozen=True)
class Letterbox:
    """How a frame maps into the network input.

    Attributes:
        frame_w: frame width in pixels.
        frame_h: frame height in pixels.
        net_w: network input width.
        net_h: network input height.
        scale: frame pixels -> network pixels.
        new_w: scaled frame width inside the network input.
        new_h: scaled frame height.
        pad_x: left padding (network pixels).
        pad_y: top padding (network pixels).
    """

    frame_w: int
    frame_h: int
    net_w: int
    net_h: int
    scale: float
    new_w: int
    new_h: int
    pad_x: int
    pad_y: int

    def to_frame(self, xyxy_net: np.ndarray) -> np.ndarray:
        """Map (N, 4) network-pixel boxes (x1, y1, x2, y2) to frame pixels, clipped to the frame.

        The inverse of the resize the frame went through: ``new_w / frame_w`` across, ``new_h / frame_h`` down
        (the rounded sizes, as darknet's ``correct_yolo_boxes``), not ``scale``, which differs from them when
        ``frame * scale`` is not a whole number of pixels (a 200x90 frame in 128x96: 58 rows, not 57.6).
        """
        out = np.empty_like(xyxy_net, dtype=np.float32)
        out[:, 0::2] = (xyxy_net[:, 0::2] - self.pad_x) * (self.frame_w / self.new_w)
        out[:, 1::2] = (xyxy_net[:, 1::2] - self.pad_y) * (self.frame_h / self.new_h)
        np.clip(out[:, 0::2], 0.0, self.frame_w, out=out[:, 0::2])
        np.clip(out[:, 1::2], 0.0, self.frame_h, out=out[:, 1::2])
        return out


def letterbox(frame_w: int, frame_h: int, net_w: int, net_h: int) -> Letterbox:
    """The letterbox of a ``frame_w`` x ``frame_h`` frame in a ``net_w`` x ``net_h`` input (centred).

    Args:
        frame_w: frame width.
        frame_h: frame height.
        net_w: network input width.
        net_h: network input height.

    Returns:
        The Letterbox geometry.
    """
    if frame_w < 1 or frame_h < 1:
        raise ValueError(f"frame size must be positive, got {frame_w}x{frame_h}")
    scale = min(net_w / frame_w, net_h / frame_h)
    new_w = min(net_w, max(1, int(round(frame_w * scale))))
    new_h = min(net_h, max(1, int(round(frame_h * scale))))
    return Letterbox(frame_w, frame_h, net_w, net_h, float(scale), new_w, new_h,
                     (net_w - new_w) // 2, (net_h - new_h) // 2)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


def head_candidates(raw: np.ndarray, head: AnchorHead, net_w: int, net_h: int, target_class: int | None,
                    conf_threshold: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The boxes of one head whose score passes ``conf_threshold`` (fast path: decodes those only).

    Args:
        raw: (1, A * (5 + classes), grid_h, grid_w) raw conv output.
        head: the head.
        net_w: network input width.
        net_h: network input height.
        target_class: class id to keep; None keeps each box's best class.
        conf_threshold: minimum objectness x class probability.

    Returns:
        (xyxy in network pixels (N, 4), scores (N,), class ids (N,)).
    """
    a, nc = head.n_anchors, head.classes
    _, ch, gh, gw = raw.shape
    if ch != a * (5 + nc):
        raise ValueError(f"head output has {ch} channels, expected {a} x (5 + {nc})")
    r = raw.reshape(a, 5 + nc, gh * gw)
    obj = _sigmoid(r[:, 4].astype(np.float32))
    if target_class is None:
        cls_prob = _sigmoid(r[:, 5:].astype(np.float32))  # (A, nc, cells)
        cls_id = np.argmax(cls_prob, axis=1)
        score = obj * np.take_along_axis(cls_prob, cls_id[:, None], axis=1)[:, 0]
    else:
        score = obj * _sigmoid(r[:, 5 + target_class].astype(np.float32))
        cls_id = np.full(score.shape, target_class, dtype=np.int64)
    ai, ci = np.nonzero(score >= conf_threshold)
    if ai.size == 0:
        empty = np.empty((0,), dtype=np.float32)
        return np.empty((0, 4), dtype=np.float32), empty, np.empty((0,), dtype=np.int64)
    t = r[ai, :4, ci].astype(np.float32)  # (N, 4): tx, ty, tw, th
    s = np.float32(head.scale_x_y)
    col = (ci % gw).astype(np.float32)
    row = (ci // gw).astype(np.float32)
    cx = (col + (_sigmoid(t[:, 0]) - 0.5) * s + 0.5) * (net_w / gw)
    cy = (row + (_sigmoid(t[:, 1]) - 0.5) * s + 0.5) * (net_h / gh)
    w = np.exp(np.minimum(t[:, 2], _MAX_LOG_WH)) * head.anchors[ai, 0]
    h = np.exp(np.minimum(t[:, 3], _MAX_LOG_WH)) * head.anchors[ai, 1]
    xyxy = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1).astype(np.float32)
    return xyxy, score[ai, ci].astype(np.float32), cls_id[ai, ci]


def nms(xyxy: np.ndarray, scores: np.ndarray, conf_threshold: float, nms_threshold: float,
        top_k: int = 0) -> np.ndarray:
    """Greedy NMS with ``cv2.dnn.NMSBoxes``; indices of the kept boxes, best score first.

    Args:
        xyxy: (N, 4) boxes (x1, y1, x2, y2).
        scores: (N,) scores.
        conf_threshold: boxes scoring below are dropped first.
        nms_threshold: IoU above which the lower-scoring box is suppressed.
        top_k: keep at most this many (0 = all).

    Returns:
        int64 indices into ``xyxy``.
    """
    if len(scores) == 0:
        return np.empty((0,), dtype=np.int64)
    xywh = np.empty_like(xyxy, dtype=np.float64)
    xywh[:, :2] = xyxy[:, :2]
    xywh[:, 2:] = xyxy[:, 2:] - xyxy[:, :2]
    # The binding accepts (N, 4) / (N,) arrays directly; its stubs only declare sequences.
    # NMSBoxes keeps scores strictly ABOVE its threshold; ours keeps those at it too (as the candidate filter
    # does), so hand it the next float32 below: a box scoring exactly conf_threshold survives both.
    below = float(np.nextafter(np.float32(conf_threshold), np.float32(-np.inf)))
    keep = cv2.dnn.NMSBoxes(xywh, scores.astype(np.float32), below,  # type: ignore[arg-type]
                            float(nms_threshold), top_k=int(top_k))
    return np.asarray(keep, dtype=np.int64).reshape(-1)


def _input_kind_for_channels(channels: int) -> InputKind:
    if channels == 1:
        return InputKind.DEPTH
    if channels == 3:
        return InputKind.RGB
    raise ValueError(f"a YOLO detector needs a 1-channel (depth) or 3-channel (RGB) network, got {channels}")


class YoloDetector(Detector):
    """Base class of the YOLO detectors: everything except the network forward pass.

    Subclasses implement ``_forward(blob)`` (raw head outputs, one per head, in ``layout.heads`` order)
    and ``backend_info()``. Nothing here reads a darknet cfg: a detector for any anchor-based YOLO
    export is a ``YoloLayout`` (``YoloLayout.from_anchors``) plus a forward pass.

    Args:
        layout: the network's heads, input channels and default input size.
        size: network input (width, height), a multiple of the largest stride; None = ``layout.default_size``.
        conf_threshold: minimum objectness x class probability of a detection.
        nms_threshold: NMS IoU threshold.
        target_class: the class that is "the target" (None: any class).
        max_depth_m: depth clip range for depth input (the project's normalisation).
        pad_value: letterbox padding in normalised units (None: 0.5 for RGB, 1.0 for depth).
    """

    name = "yolo"

    def __init__(self, layout: YoloLayout, *, size: tuple[int, int] | None = None, conf_threshold: float = 0.25,
                 nms_threshold: float = 0.45, target_class: int | None = 0,
                 max_depth_m: float = DEFAULT_MAX_DEPTH_M, pad_value: float | None = None) -> None:
        self.layout = layout
        self.input_kind = _input_kind_for_channels(layout.channels)
        net_w, net_h = layout.default_size if size is None else (int(size[0]), int(size[1]))
        layout.check_size(net_w, net_h)
        self.net_w, self.net_h = net_w, net_h
        if not 0.0 <= conf_threshold <= 1.0:
            raise ValueError(f"conf_threshold must be in [0, 1], got {conf_threshold!r}")
        if not 0.0 < nms_threshold <= 1.0:
            raise ValueError(f"nms_threshold must be in (0, 1], got {nms_threshold!r}")
        if target_class is not None and not 0 <= int(target_class) < layout.classes:
            raise ValueError(f"target_class {target_class} out of range for a {layout.classes}-class network")
        if not max_depth_m > 0:
            raise ValueError(f"max_depth_m must be positive, got {max_depth_m!r}")
        self.conf_threshold = float(conf_threshold)
        self.nms_threshold = float(nms_threshold)
        self.target_class = None if target_class is None else int(target_class)
        self.max_depth_m = float(max_depth_m)
        self.pad_value = float(DEFAULT_PAD_VALUE[self.input_kind] if pad_value is None else pad_value)
        # One preallocated input blob: the padding is written once per frame size, not per call.
        self._blob = np.empty((1, layout.channels, net_h, net_w), dtype=np.float32)
        self._geometry: Letterbox | None = None

    # ------------------------------------------------------------------ backend hooks
    @abstractmethod
    def _forward(self, blob: np.ndarray) -> list[np.ndarray]:
        """Run the network: (1, C, net_h, net_w) float32 -> raw head outputs in ``layout.heads`` order."""

    @abstractmethod
    def backend_info(self) -> dict[str, Any]:
        """Backend name, version and the options that change its speed (threads, optimisation...)."""

    # ------------------------------------------------------------------ public API
    def check_frame(self, frame: np.ndarray) -> np.ndarray:
        """Validate a frame for this detector's input kind; returns it as an array.

        Args:
            frame: (H, W) float depth in metres, or (H, W, 3) uint8 RGB.

        Returns:
            The frame as a numpy array.

        Raises:
            ValueError: wrong dtype, shape or channel count.
        """
        f = np.asarray(frame)
        if self.input_kind is InputKind.DEPTH:
            if f.ndim != 2 or not np.issubdtype(f.dtype, np.floating):
                hint = " (a 3-channel frame: use an RGB cfg, channels=3)" if f.ndim == 3 else ""
                raise ValueError(f"{self.name} expects an (H, W) floating-point depth frame in metres, got "
                                 f"dtype {f.dtype} shape {f.shape}{hint}")
        else:
            if f.ndim != 3 or f.shape[2] != 3 or f.dtype != np.uint8:
                hint = " (a 1-channel frame: use a depth cfg, channels=1)" if f.ndim == 2 else ""
                raise ValueError(f"{self.name} expects an (H, W, 3) uint8 RGB frame, got dtype {f.dtype} "
                                 f"shape {f.shape}{hint}")
        if f.shape[0] < 1 or f.shape[1] < 1:
            raise ValueError(f"{self.name}: empty frame of shape {f.shape}")
        return f

    def preprocess(self, frame: np.ndarray) -> np.ndarray:
        """Validate, letterbox and normalise one frame into the (reused) network input blob.

        Args:
            frame: a frame of ``input_kind``.

        Returns:
            The (1, C, net_h, net_w) float32 blob (owned by the detector; copy it to keep it).
        """
        f = self.check_frame(frame)
        fh, fw = f.shape[:2]
        g = self._geometry
        if g is None or (g.frame_w, g.frame_h) != (fw, fh):
            g = self._geometry = letterbox(fw, fh, self.net_w, self.net_h)
            self._blob.fill(self.pad_value)
        if (g.new_w, g.new_h) != (fw, fh):
            f = cv2.resize(f, (g.new_w, g.new_h), interpolation=cv2.INTER_LINEAR)
        region = self._blob[0, :, g.pad_y:g.pad_y + g.new_h, g.pad_x:g.pad_x + g.new_w]
        if self.input_kind is InputKind.DEPTH:
            region[0] = normalize_depth(f, self.max_depth_m)
        else:
            np.multiply(np.moveaxis(f, 2, 0), np.float32(1.0 / 255.0), out=region, casting="unsafe")
        return self._blob

    def raw_outputs(self, frame: np.ndarray) -> list[np.ndarray]:
        """The raw head tensors for one frame (what the backends are compared on)."""
        return self._forward(self.preprocess(frame))

    def detect_all(self, frame: np.ndarray) -> list[Detection]:
        """Every detection of the target class after NMS, best first, in frame pixels.

        Args:
            frame: a frame of ``input_kind``.

        Returns:
            Detections sorted by confidence (descending); empty when none passes the threshold.
        """
        outs = self.raw_outputs(frame)
        return self.postprocess(outs)

    def postprocess(self, outs: list[np.ndarray]) -> list[Detection]:
        """Raw head outputs (of the last preprocessed frame) -> detections in frame pixels."""
        g = self._geometry
        if g is None:
            raise ValueError("postprocess() needs a frame preprocessed first")
        heads = self.layout.heads
        if len(outs) != len(heads):
            raise ValueError(f"backend returned {len(outs)} outputs for {len(heads)} heads")
        boxes, scores = [], []
        for raw, head in zip(outs, heads, strict=True):
            b, s, _ = head_candidates(raw, head, self.net_w, self.net_h, self.target_class, self.conf_threshold)
            boxes.append(b)
            scores.append(s)
        xyxy_net = np.concatenate(boxes)
        if xyxy_net.shape[0] == 0:
            return []
        xyxy = g.to_frame(xyxy_net)
        score = np.concatenate(scores)
        # A box entirely in the letterbox padding clips to zero area: not in the frame, drop it.
        inside = (xyxy[:, 2] > xyxy[:, 0]) & (xyxy[:, 3] > xyxy[:, 1])
        xyxy, score = xyxy[inside], score[inside]
        keep = nms(xyxy, score, self.conf_threshold, self.nms_threshold)
        return [Detection(float(xyxy[k, 0]), float(xyxy[k, 1]), float(xyxy[k, 2]), float(xyxy[k, 3]),
                          float(score[k])) for k in keep]

    def detect(self, frame: np.ndarray) -> Detection | None:
        """The best-scoring detection of the target class, or None.

        Args:
            frame: (H, W) depth in metres or (H, W, 3) uint8 RGB, per ``input_kind``.

        Returns:
            The target's Detection (frame pixels, pixel-edge), or None.
        """
        dets = self.detect_all(frame)
        return dets[0] if dets else None

    def describe(self) -> dict[str, Any]:
        d: dict[str, Any] = super().describe()
        d.update(cfg=self.layout.source, size=f"{self.net_w}x{self.net_h}",
                 classes=self.layout.classes, target_class=self.target_class,
                 conf_threshold=self.conf_threshold, nms_threshold=self.nms_threshold,
                 pad_value=self.pad_value, max_depth_m=self.max_depth_m)
        d.update(self.backend_info())
        return d
