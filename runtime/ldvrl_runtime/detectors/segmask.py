"""Bounding box read off a segmentation mask (the paper's proposed detector, section 4.6)."""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np

from ldvrl_runtime.detectors.base import Detection, Detector, InputKind


class SegMaskDetector(Detector):
    """Box of the pixels that carry the target's id (or colour) in a segmentation frame.

    Args:
        target_id: integer id of the target in an (H, W) id mask (PyBullet's body unique id).
        target_color: alternatively, the target's RGB colour in an (H, W, 3) uint8 mask (AirSim style).
        blobs: what to do when the target's pixels form several separate blobs (partly occluded
            target): ``"union"`` (default) boxes all of them; ``"largest"`` boxes the largest
            8-connected blob only.
        min_pixels: fewer target pixels than this count as "not visible".

    An empty mask (no target pixel) gives None.
    """

    name = "seg"
    input_kind = InputKind.SEGMENTATION

    def __init__(self, target_id: int | None = None, target_color: tuple[int, int, int] | None = None,
                 blobs: Literal["union", "largest"] = "union", min_pixels: int = 1) -> None:
        if (target_id is None) == (target_color is None):
            raise ValueError("SegMaskDetector needs exactly one of target_id or target_color")
        if blobs not in ("union", "largest"):
            raise ValueError(f"SegMaskDetector blobs must be 'union' or 'largest', got {blobs!r}")
        if not isinstance(min_pixels, int) or min_pixels < 1:
            raise ValueError(f"SegMaskDetector min_pixels must be an integer >= 1, got {min_pixels!r}")
        self.target_id = None if target_id is None else int(target_id)
        self.target_color = None if target_color is None else np.array(target_color, dtype=np.uint8)
        self.blobs = blobs
        self.min_pixels = min_pixels

    def target_pixels(self, frame: np.ndarray) -> np.ndarray:
        """Boolean (H, W) mask of the target's pixels; validates the frame."""
        m = np.asarray(frame)
        if self.target_id is not None:
            if m.ndim != 2 or not np.issubdtype(m.dtype, np.integer):
                raise ValueError(f"SegMaskDetector(target_id) expects an (H, W) integer id mask, "
                                 f"got dtype {m.dtype} shape {m.shape}")
            return m == self.target_id
        if m.ndim != 3 or m.shape[2] != 3 or m.dtype != np.uint8:
            raise ValueError(f"SegMaskDetector(target_color) expects an (H, W, 3) uint8 colour mask, "
                             f"got dtype {m.dtype} shape {m.shape}")
        c = self.target_color
        return (m[..., 0] == c[0]) & (m[..., 1] == c[1]) & (m[..., 2] == c[2])  # type: ignore[index]

    def detect(self, frame: np.ndarray) -> Detection | None:
        hit = self.target_pixels(frame)
        if self.blobs == "largest":
            return self._largest_blob(hit)
        cols = np.flatnonzero(hit.any(axis=0))
        if cols.size == 0:
            return None
        rows = np.flatnonzero(hit.any(axis=1))
        if self.min_pixels > 1 and int(np.count_nonzero(hit)) < self.min_pixels:
            return None
        return Detection(float(cols[0]), float(rows[0]), float(cols[-1] + 1), float(rows[-1] + 1), 1.0)

    def _largest_blob(self, hit: np.ndarray) -> Detection | None:
        n, _, stats, _ = cv2.connectedComponentsWithStats(hit.astype(np.uint8), connectivity=8)
        if n <= 1:
            return None
        k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        x, y, w, h, area = (int(v) for v in stats[k])
        if area < self.min_pixels:
            return None
        return Detection(float(x), float(y), float(x + w), float(y + h), 1.0)

    def describe(self) -> dict[str, object]:
        d = super().describe()
        d.update(blobs=self.blobs, min_pixels=self.min_pixels)
        return d
