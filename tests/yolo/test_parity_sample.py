"""OpenCV (darknet files) and ONNX Runtime (exported ONNX) agree on the recorded simulator sample.

The weights are seeded and untrained, so the boxes are arbitrary; the comparison is made meaningful by
(1) comparing the raw head tensors, which every weight value influences, and (2) lowering the
confidence threshold so that every frame yields many boxes, all of which must match (not just the best).
"""

from __future__ import annotations

import pytest

from ldvrl_bench.bench.detect import DetectConfig, parity_report


@pytest.mark.parametrize("kind", ["depth", "rgb"])
def test_yolov4_tiny_boxes_agree_within_1px_on_the_sample(tmp_path, shipped_sample, kind):
    cfg = DetectConfig(method="yolov4-tiny", input_kind=kind, threads=1)
    rep = parity_report(cfg, shipped_sample, conf_threshold=0.1, generated_dir=tmp_path)
    assert rep["frames"] == len(shipped_sample)
    assert rep["count_mismatches"] == 0
    assert rep["max_box_diff_px"] <= 1.0
    assert rep["max_top1_diff_px"] <= 1.0
    assert rep["max_raw_abs_diff"] < 1e-3
    assert rep["max_confidence_diff"] < 1e-4
    assert rep["boxes_compared"] >= 2 * len(shipped_sample)  # many boxes per frame were compared
