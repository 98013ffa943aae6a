"""The detector architecture names, below both the registry and the detectors that read them.

``registry`` builds and lists detectors by these names; ``onnx_ultralytics`` checks a file's ``ldvrl.arch``
against them. Both import them from here, so neither imports the other for a name list.
"""

from __future__ import annotations

__all__ = ["ULTRALYTICS_ARCHS", "YOLO_ARCHS"]

#: The YOLO architectures the registry builds (a trained file's name starts with one of them).
YOLO_ARCHS = ("yolov4-tiny", "yolov4")
#: The Ultralytics architectures (anchor-free, ``onnx_ultralytics.OnnxUltralyticsDetector``): trained files only,
#: from ``ldvrl-bench train-detector --arch yolo11n|yolov8n`` (no seeded variant: timing uses the trained file).
ULTRALYTICS_ARCHS = ("yolo11n", "yolov8n")
