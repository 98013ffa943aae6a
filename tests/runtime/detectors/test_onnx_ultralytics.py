"""OnnxUltralyticsDetector on a hand-built ONNX graph whose output is known: exact decoded boxes.

The graph ignores its input (output = a constant + 0 x mean(input)), so every box below is computed by hand
from the constant columns: ``(cx, cy, w, h)`` in network pixels -> ``(x1, y1, x2, y2)``, minus the letterbox
padding (a 128x72 frame in 128x96: 12 rows top, scale 1), clipped to the frame, then NMS at IoU 0.7.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from ultralytics_onnx import META, constant_model  # tests/ is on sys.path (conftest)

from ldvrl_runtime import paths
from ldvrl_runtime.detectors import DetectorOptions, build_detector
from ldvrl_runtime.detectors import registry as reg
from ldvrl_runtime.detectors.model_files import sha256_file, sidecar_path
from ldvrl_runtime.detectors.onnx_ultralytics import (
    ULTRALYTICS_PAD_VALUE,
    OnnxUltralyticsDetector,
    is_ultralytics_metadata,
    ultralytics_class_names,
)

# columns: cx, cy, w, h (network pixels), score of class 0
COLUMNS = {
    "A": (64.0, 48.0, 20.0, 10.0, 0.9),   # net (54, 43, 74, 53)  -> frame (54, 31, 74, 41)
    "B": (65.0, 48.0, 20.0, 10.0, 0.8),   # net (55, 43, 75, 53): IoU with A = 19*10 / (200+200-190) = 0.905
    "C": (30.0, 50.0, 10.0, 10.0, 0.2),   # below the 0.25 threshold
    "D": (20.0, 30.0, 8.0, 8.0, 0.5),     # net (16, 26, 24, 34)  -> frame (16, 14, 24, 22)
    "E": (64.0, 5.0, 10.0, 6.0, 0.95),    # net y 2..8: wholly in the top padding (frame y -10..-4): dropped
    "F": (100.0, 80.0, 10.0, 10.0, 0.3),  # net (95, 75, 105, 85) -> frame (95, 63, 105, 73), y2 clipped to 72
}
BOX = {"A": (54.0, 31.0, 74.0, 41.0), "B": (55.0, 31.0, 75.0, 41.0), "D": (16.0, 14.0, 24.0, 22.0),
       "F": (95.0, 63.0, 105.0, 72.0)}


def _output(names: str = "ACDEFB", extra_class_rows: list[list[float]] | None = None) -> np.ndarray:
    cols = [COLUMNS[n] for n in names]
    rows = [[c[i] for c in cols] for i in range(5)] + (extra_class_rows or [])
    return np.asarray(rows, dtype=np.float32)[None]  # (1, 4 + classes, N)


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    return constant_model(tmp_path_factory.mktemp("ultra") / "yolo11n-target-rgb.onnx", _output(), META)


FRAME = np.full((72, 128, 3), 200, dtype=np.uint8)


def _boxes(dets) -> list[tuple[float, ...]]:
    return [(d.x1, d.y1, d.x2, d.y2) for d in dets]


def test_decode_threshold_padding_clip_and_nms_give_the_hand_computed_boxes(model):
    det = OnnxUltralyticsDetector(model, intra_op_threads=1)
    dets = det.detect_all(FRAME)
    # A beats B (IoU 0.905 > 0.7), C is under 0.25, E lies in the padding; best first: A 0.9, D 0.5, F 0.3
    assert _boxes(dets) == [BOX["A"], BOX["D"], BOX["F"]]
    assert [d.confidence for d in dets] == pytest.approx([0.9, 0.5, 0.3])
    assert _boxes([det.detect(FRAME)]) == [BOX["A"]]


def test_a_looser_nms_keeps_the_overlapping_box_and_a_higher_threshold_drops_the_weak(model):
    loose = OnnxUltralyticsDetector(model, nms_threshold=0.95, intra_op_threads=1)  # 0.905 < 0.95: B stays
    assert _boxes(loose.detect_all(FRAME)) == [BOX["A"], BOX["B"], BOX["D"], BOX["F"]]
    # 0.5 passes 0.45, 0.3 does not (not 0.5 itself: THE nms, cv2.dnn.NMSBoxes, keeps scores > threshold only)
    strict = OnnxUltralyticsDetector(model, conf_threshold=0.45, intra_op_threads=1)
    assert _boxes(strict.detect_all(FRAME)) == [BOX["A"], BOX["D"]]


def test_the_letterbox_pads_with_ultralytics_grey_and_centres_the_frame(model):
    det = OnnxUltralyticsDetector(model, intra_op_threads=1)
    blob = det.preprocess(FRAME)
    assert blob.shape == (1, 3, 96, 128)
    assert ULTRALYTICS_PAD_VALUE == pytest.approx(114 / 255)
    np.testing.assert_array_equal(blob[0, :, :12], np.float32(114 / 255))   # (96 - 72) // 2 = 12 rows on top
    np.testing.assert_array_equal(blob[0, :, 84:], np.float32(114 / 255))   # and 12 below (12 + 72 = 84)
    np.testing.assert_array_equal(blob[0, :, 12:84], np.float32(200) * np.float32(1 / 255))  # as multiplied


def test_a_416_input_scales_the_boxes_back_by_the_letterbox(tmp_path):
    # 128x72 in 416x416: scale 3.25 -> 416x234, pad (416 - 234) // 2 = 91 rows; net box (54, 100, 74, 130)
    # -> frame x 54 / 3.25 .. 74 / 3.25 = 16.615 .. 22.769, y (100 - 91) / 3.25 .. (130 - 91) / 3.25 = 2.769 .. 12
    p = constant_model(tmp_path / "m.onnx", np.asarray([[[64.0], [115.0], [20.0], [30.0], [0.9]]]), META)
    (d,) = OnnxUltralyticsDetector(p, size=(416, 416), intra_op_threads=1).detect_all(FRAME)
    assert (d.x1, d.y1, d.x2, d.y2) == pytest.approx((54 / 3.25, 9 / 3.25, 74 / 3.25, 12.0), abs=1e-4)


def test_class_choice_with_two_classes(tmp_path):
    # row 4 = class 0, row 5 = class 1; column A: 0.9 / 0.1, column D: 0.5 / 0.6
    out = _output("AD", extra_class_rows=[[0.1, 0.6]])
    p = constant_model(tmp_path / "two.onnx", out, {**META, "names": "{0: 'target', 1: 'other'}"})
    assert _boxes(OnnxUltralyticsDetector(p, target_class=1).detect_all(FRAME)) == [BOX["D"]]  # A's 0.1 < 0.25
    best = OnnxUltralyticsDetector(p, target_class=None).detect_all(FRAME)
    assert _boxes(best) == [BOX["A"], BOX["D"]] and [d.confidence for d in best] == pytest.approx([0.9, 0.6])


def test_metadata_recognition_and_class_names():
    assert is_ultralytics_metadata(META)
    assert not is_ultralytics_metadata({"ldvrl.darknet_cfg": "[net]"})
    assert not is_ultralytics_metadata({"task": "segment", "names": "{0: 'a'}"})
    assert ultralytics_class_names({"names": "{0: 'a', 1: 'b'}"}, "m") == ["a", "b"]
    with pytest.raises(ValueError, match=r"^m: 'names' metadata must map class ids 0\.\.N-1 to names, got"):
        ultralytics_class_names({"names": "{1: 'a'}"}, "m")
    with pytest.raises(ValueError, match=r"^m: no readable 'names' metadata"):
        ultralytics_class_names({"names": "__import__('os')"}, "m")  # literal_eval: never run as code


def test_bad_files_are_one_clear_error(tmp_path):
    darknet = constant_model(tmp_path / "d.onnx", _output(), {"ldvrl.darknet_cfg": "[net]"})
    with pytest.raises(ValueError, match=r"is not an Ultralytics detection export .* runs as yolov4-tiny"):
        OnnxUltralyticsDetector(darknet)
    rows = constant_model(tmp_path / "r.onnx", _output(), {**META, "names": "{0: 'a', 1: 'b'}"})
    with pytest.raises(ValueError, match=r"output has 5 rows, expected 4 \+ 2 classes"):
        OnnxUltralyticsDetector(rows)
    fixed = constant_model(tmp_path / "f.onnx", _output(), META, fixed=(128, 128))
    with pytest.raises(ValueError, match=r"has a fixed input size 128x128; requested 128x96"):
        OnnxUltralyticsDetector(fixed, size=(128, 96))
    assert OnnxUltralyticsDetector(fixed).preprocess(FRAME).shape == (1, 3, 128, 128)  # its own size by default
    with pytest.raises(FileNotFoundError, match=r"ONNX model not found: .*nope\.onnx; train and export one with "
                                                r"`ldvrl-bench train-detector --arch yolo11n"):
        OnnxUltralyticsDetector(tmp_path / "nope.onnx")
    with pytest.raises(ValueError, match=r"expects an \(H, W, 3\) uint8 RGB frame"):
        OnnxUltralyticsDetector(fixed).detect(np.zeros((72, 128), np.float32))


@pytest.fixture
def weights(tmp_path, monkeypatch) -> Path:
    d = tmp_path / "weights"
    d.mkdir()
    monkeypatch.setenv(paths.ENV_FOLDER["weights"], str(d))
    return d


def test_the_registry_builds_a_given_file_and_the_shipped_trained_one(model, weights):
    given = build_detector("yolo11n", DetectorOptions(onnx=str(model), input_kind="rgb", threads=1))
    assert isinstance(given, OnnxUltralyticsDetector) and _boxes(given.detect_all(FRAME))[0] == BOX["A"]
    with pytest.raises(FileNotFoundError, match=r"^no trained yolo11n in .*weights; train and ship one with "
                                                r"`ldvrl-bench train-detector --arch yolo11n"):
        build_detector("yolo11n", DetectorOptions(input_kind="rgb"))
    assert reg.model_summary("yolo11n", DetectorOptions(input_kind="rgb")) == \
        "yolo11n (rgb, ort): no trained file shipped"
    shipped = weights / "yolo11n-target-rgb.onnx"
    shutil.copyfile(model, shipped)
    sidecar_path(shipped).write_text(json.dumps({"sha256": sha256_file(shipped), "trained": True, "arch": "yolo11n",
                                                 "input_kind": "rgb"}))
    (found,) = reg.trained_models(weights)
    assert (found.arch, found.input_kind, found.backend) == ("yolo11n", "rgb", "ort")
    det = build_detector("yolo11n", DetectorOptions(input_kind="rgb", threads=1))
    assert isinstance(det, OnnxUltralyticsDetector) and det.onnx_path == shipped
    assert reg.model_summary("yolo11n", DetectorOptions(input_kind="rgb")) == \
        "yolo11n (rgb, ort): trained weights/yolo11n-target-rgb.onnx"
    assert reg.find_trained("yolov8n", "rgb", "ort", weights) is None  # a yolo11n file is not a yolov8n one
    assert reg.get_detector("yolov8n").backends == ("ort",) and reg.get_detector("yolo11n").input_kinds == ("rgb",)


def test_a_depth_export_is_refused_by_the_rgb_entry(tmp_path, weights):
    depth = constant_model(tmp_path / "depth.onnx", _output(), META, channels=1)
    with pytest.raises(ValueError, match=r"depth\.onnx reads depth frames; the yolo11n detector reads rgb"):
        build_detector("yolo11n", DetectorOptions(onnx=str(depth), input_kind="rgb"))
