"""Backend agreement: OpenCV DNN (darknet files) vs ONNX Runtime (the export) on the same weights and frames."""

from __future__ import annotations

import os
from dataclasses import replace
from typing import Any

import numpy as np

from ldvrl_bench.bench.detect.config import DetectConfig, model_files_for
from ldvrl_bench.bench.frames_sample import FrameSample, load_sample
from ldvrl_runtime.detectors.registry import build_detector
from ldvrl_runtime.detectors.yolo import YoloDetector


def parity_report(cfg: DetectConfig, sample: FrameSample | None = None, conf_threshold: float = 0.1,
                  generated_dir: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """How closely OpenCV DNN (darknet files) and ONNX Runtime (the export) agree on the sample.

    Same weights, every frame of the sample, every box after NMS (the threshold is lowered so that the
    untrained weights give many boxes per frame), plus the raw head tensors.

    Args:
        cfg: a YOLO configuration (method, input, size, threads; the backend field is ignored).
        sample: frames (default: load ``cfg.sample``).
        conf_threshold: detection threshold of both detectors.
        generated_dir: where generated model files go.

    Returns:
        ``max_box_diff_px`` (over all boxes, matched as sets), ``max_top1_diff_px`` (the box ``detect``
        returns), ``reordered_boxes`` (positions where near-tied scores came out of NMS in another
        order), ``max_raw_abs_diff``, ``max_confidence_diff``, ``boxes_compared``, ``frames``,
        ``count_mismatches`` (frames where the two found a different number of boxes).
    """
    if not cfg.is_yolo:
        raise ValueError("parity compares the two YOLO backends; choose --method yolov4-tiny or yolov4")
    sample = sample if sample is not None else load_sample(cfg.sample)
    files = model_files_for(replace(cfg, backend="ort"), generated_dir)

    def on(backend: str) -> YoloDetector:
        row = replace(cfg, backend=backend, conf_threshold=conf_threshold)
        det = build_detector(cfg.method, row.detector_options(files))
        if not isinstance(det, YoloDetector):
            raise TypeError(f"registry entry {cfg.method!r} did not build a YOLO detector")
        return det

    cv, ox = on("opencv"), on("ort")
    worst_px = worst_raw = worst_conf = worst_top1 = 0.0
    boxes = mismatches = reordered = 0
    frames = sample.frames(cfg.input_kind)[: cfg.frames] if cfg.frames else sample.frames(cfg.input_kind)
    for frame in frames:
        ra, rb = cv.raw_outputs(frame), ox.raw_outputs(frame)
        worst_raw = max([worst_raw] + [float(np.abs(a - b).max()) for a, b in zip(ra, rb, strict=True)])
        da, db = cv.postprocess(ra), ox.postprocess(rb)
        if len(da) != len(db):
            mismatches += 1
        if not da or not db:  # nothing to pair (a difference in count is counted above)
            continue
        a = np.array([d.as_box() for d in da], dtype=np.float64)
        b = np.array([d.as_box() for d in db], dtype=np.float64)
        ca = np.array([d.confidence for d in da])
        cb = np.array([d.confidence for d in db])
        # Set distance (symmetric Hausdorff over max-coordinate differences): boxes whose scores tie to
        # ~1e-6 may come out of NMS in a different order, so compare as sets, not position by position.
        dist = np.abs(a[:, None, :] - b[None, :, :]).max(axis=2)
        worst_px = max(worst_px, float(dist.min(axis=1).max()), float(dist.min(axis=0).max()))
        nearest = dist.argmin(axis=1)
        worst_conf = max(worst_conf, float(np.abs(ca - cb[nearest]).max()))
        n = min(len(a), len(b))
        reordered += int((np.abs(a[:n] - b[:n]).max(axis=1) > 1.0).sum())
        worst_top1 = max(worst_top1, float(np.abs(a[0] - b[0]).max()))
        boxes += len(a)
    return {"label": cfg.label.replace(f"/{cfg.backend}/", "/opencv-vs-ort/"), "frames": len(frames),
            "boxes_compared": boxes, "count_mismatches": mismatches, "max_box_diff_px": worst_px,
            "max_top1_diff_px": worst_top1, "reordered_boxes": reordered,
            "max_raw_abs_diff": worst_raw, "max_confidence_diff": worst_conf, "conf_threshold": conf_threshold,
            "weights": str(files.weights), "onnx": str(files.onnx)}
