"""Training augmentation for the detector: what varies in flight, and nothing that breaks depth.

Per frame, from one ``numpy.random.Generator`` (seeded by the trainer from (seed, epoch, batch), so a
resumed run draws the same augmentations):

* **horizontal flip** (p = ``flip_p``): the scene is left-right symmetric in distribution; boxes mirrored.
* **scale / translate** (p = ``affine_p``): zoom about the centre by ``U(1 - scale, 1 + scale)`` and shift
  by ``U(-translate, translate)`` of the frame size; the uncovered border is the letterbox padding value
  (RGB grey, depth "far"). Boxes move with the image and are clipped to the frame, which is what the
  labeller's box of a partly visible target is; a box left thinner than ``min_box_px`` is dropped (the
  labeller would not call that target visible). Depth uses nearest-neighbour resampling, so no depth
  value is invented at object edges.
* **HSV jitter** (RGB only): hue shift, saturation and value gains (OpenCV HSV, uint8 lookup tables).
* **depth noise** (depth only), in metres: per-pixel Gaussian noise of ``U(0, depth_noise_rel)`` x depth
  (a stereo/ToF-like error growing with range) and a fraction ``U(0, dropout_p)`` of pixels lost to
  "no return", which the runtime reads as far (``normalize_depth`` maps NaN to 1). Pixels at max range
  stay there. No HSV, no contrast or brightness change on depth: a depth value is a distance.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ldvrl_bench.yolo.data import pad_value
from ldvrl_runtime.frames import DEFAULT_MAX_DEPTH_M


@dataclass(frozen=True)
class AugmentConfig:
    """Augmentation strengths (0 / 1.0 disables each).

    Attributes:
        flip_p: probability of a horizontal flip.
        affine_p: probability of a scale/translate.
        scale: zoom range ``1 +- scale``.
        translate: shift range as a fraction of the frame size.
        min_box_px: boxes narrower or lower than this after clipping are dropped.
        hue: hue shift range, fraction of the hue circle (RGB).
        saturation: saturation gain range ``1 +- saturation`` (RGB).
        value: value (brightness) gain range ``1 +- value`` (RGB).
        depth_noise_rel: max per-pixel noise std as a fraction of the depth (depth).
        dropout_p: max fraction of depth pixels turned into "no return" (depth).
        max_depth_m: the depth codes' range in metres (the runtime's ``DEFAULT_MAX_DEPTH_M``).
    """

    flip_p: float = 0.5
    affine_p: float = 0.5
    scale: float = 0.25
    translate: float = 0.1
    min_box_px: float = 2.0
    hue: float = 0.02
    saturation: float = 0.4
    value: float = 0.4
    depth_noise_rel: float = 0.02
    dropout_p: float = 0.01
    max_depth_m: float = DEFAULT_MAX_DEPTH_M


NO_AUGMENT = AugmentConfig(flip_p=0.0, affine_p=0.0, scale=0.0, translate=0.0, hue=0.0, saturation=0.0, value=0.0,
                           depth_noise_rel=0.0, dropout_p=0.0)


def flip_boxes(boxes: np.ndarray, width: int) -> np.ndarray:
    """Mirror (k, 5) ``cls, x1, y1, x2, y2`` pixel boxes in a frame ``width`` pixels wide."""
    out = boxes.copy()
    out[:, 1], out[:, 3] = width - boxes[:, 3], width - boxes[:, 1]
    return out


def affine_boxes(boxes: np.ndarray, matrix: np.ndarray, width: int, height: int, min_box_px: float) -> np.ndarray:
    """Boxes under an axis-aligned affine ``[[s, 0, tx], [0, s, ty]]``, clipped to the frame; thin ones dropped."""
    out = boxes.copy()
    s, tx, ty = matrix[0, 0], matrix[0, 2], matrix[1, 2]
    out[:, 1::2] = np.clip(boxes[:, 1::2] * s + tx, 0, width)
    out[:, 2::2] = np.clip(boxes[:, 2::2] * s + ty, 0, height)
    keep = ((out[:, 3] - out[:, 1]) >= min_box_px) & ((out[:, 4] - out[:, 2]) >= min_box_px)
    return out[keep]


def _hsv_jitter(rgb: np.ndarray, rng: np.random.Generator, cfg: AugmentConfig) -> np.ndarray:
    dh = rng.uniform(-cfg.hue, cfg.hue) * 180.0
    gs = rng.uniform(1 - cfg.saturation, 1 + cfg.saturation)
    gv = rng.uniform(1 - cfg.value, 1 + cfg.value)
    hue, sat, val = cv2.split(cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV))
    x = np.arange(256, dtype=np.float32)
    lut_h = np.mod(x + dh, 180).astype(np.uint8)
    lut_s = np.clip(x * gs, 0, 255).astype(np.uint8)
    lut_v = np.clip(x * gv, 0, 255).astype(np.uint8)
    hsv = cv2.merge((cv2.LUT(hue, lut_h), cv2.LUT(sat, lut_s), cv2.LUT(val, lut_v)))
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)


def _depth_noise(codes: np.ndarray, rng: np.random.Generator, cfg: AugmentConfig) -> np.ndarray:
    """uint8 depth codes (H, W, 1) -> noisy normalised depth (H, W, 1) float32 in [0, 1]."""
    d = codes.astype(np.float32) * np.float32(cfg.max_depth_m / 255.0)
    far = codes == 255
    rel = rng.uniform(0.0, cfg.depth_noise_rel)
    d = d + rng.standard_normal(d.shape, dtype=np.float32) * np.float32(rel) * d
    drop = rng.random(d.shape) < rng.uniform(0.0, cfg.dropout_p)
    x = np.clip(d / np.float32(cfg.max_depth_m), 0.0, 1.0)
    x[far | drop] = 1.0
    return x.astype(np.float32)


def augment(frame: np.ndarray, boxes: np.ndarray, kind: str, rng: np.random.Generator,
            cfg: AugmentConfig) -> tuple[np.ndarray, np.ndarray]:
    """Augment one frame and its boxes.

    Args:
        frame: (H, W, C) uint8: RGB, or depth codes with C = 1.
        boxes: (k, 5) float32 ``cls, x1, y1, x2, y2`` in frame pixels.
        kind: ``"rgb"`` or ``"depth"``.
        rng: the generator every random draw comes from.
        cfg: strengths.

    Returns:
        ((H, W, C) float32 normalised to [0, 1] as the runtime normalises, the transformed boxes).
    """
    h, w = frame.shape[:2]
    img = frame
    if rng.random() < cfg.flip_p:
        img = np.ascontiguousarray(img[:, ::-1])
        boxes = flip_boxes(boxes, w)
    if rng.random() < cfg.affine_p:
        s = rng.uniform(1 - cfg.scale, 1 + cfg.scale)
        tx = rng.uniform(-cfg.translate, cfg.translate) * w + (1 - s) * w / 2
        ty = rng.uniform(-cfg.translate, cfg.translate) * h + (1 - s) * h / 2
        m = np.array([[s, 0, tx], [0, s, ty]], dtype=np.float64)
        border = int(round(pad_value(kind) * 255))
        interp = cv2.INTER_LINEAR if kind == "rgb" else cv2.INTER_NEAREST
        img = cv2.warpAffine(img, m, (w, h), flags=interp, borderMode=cv2.BORDER_CONSTANT,
                             borderValue=(border,) * 3).reshape(h, w, -1)
        boxes = affine_boxes(boxes, m, w, h, cfg.min_box_px)
    if kind == "rgb":
        if cfg.hue or cfg.saturation or cfg.value:
            img = _hsv_jitter(img, rng, cfg)
        return img.astype(np.float32) * np.float32(1.0 / 255.0), boxes
    if cfg.depth_noise_rel or cfg.dropout_p:
        return _depth_noise(img, rng, cfg), boxes
    return img.astype(np.float32) * np.float32(1.0 / 255.0), boxes
