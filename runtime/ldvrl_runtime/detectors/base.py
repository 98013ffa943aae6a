"""One detector interface: a frame in, the target's box (or None) out."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from enum import Enum

import numpy as np

from ldvrl_runtime.frames import FRAME_KINDS, NO_BOX


class InputKind(str, Enum):
    """What kind of frame a detector consumes: the values are exactly ``ldvrl_runtime.frames.FRAME_KINDS``."""

    DEPTH = "depth"  # (H, W) float metres
    RGB = "rgb"  # (H, W, 3) uint8
    SEGMENTATION = "segmentation"  # (H, W) integer ids, or (H, W, 3) uint8 colours


if tuple(k.value for k in InputKind) != FRAME_KINDS:  # one list of frame kinds, not two
    raise ImportError(f"InputKind {[k.value for k in InputKind]} differs from frames.FRAME_KINDS {FRAME_KINDS}")


@dataclass(frozen=True)
class Detection:
    """The target's box in pixel-edge coordinates of the input frame, with a confidence in [0, 1]."""

    x1: float
    y1: float
    x2: float
    y2: float
    confidence: float = 1.0

    @property
    def height(self) -> float:
        return self.y2 - self.y1

    @property
    def width(self) -> float:
        return self.x2 - self.x1

    def as_box(self) -> np.ndarray:
        """(x1, y1, x2, y2) float32, the observation's ``bounding_box`` layout."""
        return np.array([self.x1, self.y1, self.x2, self.y2], dtype=np.float32)


def detection_to_box(det: Detection | None) -> np.ndarray:
    """A detection, or None, as the observation's 4-vector (``NO_BOX`` for None)."""
    return NO_BOX.copy() if det is None else det.as_box()


class Detector(ABC):
    """Base class of every detector.

    Subclasses set ``name`` and ``input_kind`` and implement ``detect``. ``detect`` must validate its
    input and raise ``ValueError`` with a clear message on a wrong shape, dtype or channel count.
    """

    name: str = "detector"
    input_kind: InputKind = InputKind.DEPTH

    @abstractmethod
    def detect(self, frame: np.ndarray) -> Detection | None:
        """Find the target in one frame.

        Args:
            frame: one image of the kind ``input_kind`` describes.

        Returns:
            The target's Detection, or None when it is not found.
        """

    def describe(self) -> dict[str, object]:
        """Settings that belong in a result file (name, input kind, backend options...)."""
        return {"name": self.name, "input_kind": self.input_kind.value}
