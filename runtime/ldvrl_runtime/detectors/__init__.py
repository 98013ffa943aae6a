"""Interchangeable target detectors behind one interface (`Detector`), built by name from one registry.

``SegMaskDetector`` and ``DarknetYoloDetector`` (numpy + OpenCV) and the registry (``build_detector("seg" |
"yolov4-tiny" | "yolov4", DetectorOptions(...))``) are imported eagerly. ``OnnxYoloDetector`` is imported on
first use, so that code that only needs the segmentation detector (the simulator) does not pay for importing
ONNX Runtime.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from ldvrl_runtime.detectors.base import Detection, Detector, InputKind, detection_to_box
from ldvrl_runtime.detectors.darknet_yolo import DarknetYoloDetector
from ldvrl_runtime.detectors.registry import (
    DetectorEntry,
    DetectorOptions,
    build_detector,
    detector_names,
    get_detector,
    register,
)
from ldvrl_runtime.detectors.segmask import SegMaskDetector

if TYPE_CHECKING:
    from ldvrl_runtime.detectors.onnx_yolo import OnnxYoloDetector

__all__ = ["DarknetYoloDetector", "Detection", "Detector", "DetectorEntry", "DetectorOptions", "InputKind",
           "OnnxYoloDetector", "SegMaskDetector", "build_detector", "detection_to_box", "detector_names",
           "get_detector", "register"]


def __getattr__(name: str) -> Any:
    if name == "OnnxYoloDetector":
        from ldvrl_runtime.detectors.onnx_yolo import OnnxYoloDetector  # lazy: it imports onnxruntime

        return OnnxYoloDetector
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
