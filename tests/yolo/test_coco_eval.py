"""COCO evaluation: exact mAP on hand-made ground truth, the split reader's checks, any Detector over a split.

Every expected number is worked out by hand in the comments from COCO's rules: a detection matches a ground
truth when IoU >= t; AP is the mean over the 101 recall points 0.00, 0.01, ..., 1.00 of the interpolated
precision (the best precision at any recall >= that point); mAP@0.5:0.95 averages AP over t = 0.50, 0.55,
..., 0.95 (10 thresholds).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from ldvrl_bench.yolo.coco_eval import (
    AREA_RANGES,
    check_model_classes,
    coco_metrics,
    evaluate_detector,
    load_split,
)
from ldvrl_runtime.detectors.base import Detection, Detector, InputKind

W, H = 128, 72
CATS = [{"id": 1, "name": "target"}]


def gt_of(boxes: dict[int, list[float] | None]) -> dict:
    """COCO ground truth: image id -> its one box [x, y, w, h] (None = no target)."""
    images = [{"id": i, "file_name": f"{i:06d}.png", "width": W, "height": H} for i in boxes]
    anns = [{"id": i, "image_id": i, "category_id": 1, "bbox": b, "area": b[2] * b[3], "iscrowd": 0}
            for i, b in boxes.items() if b is not None]
    return {"images": images, "annotations": anns, "categories": CATS}


def det(image_id: int, bbox: list[float], score: float) -> dict:
    return {"image_id": image_id, "category_id": 1, "bbox": bbox, "score": score}


# two images with a 10x10 target, two empty ones
GT = gt_of({1: [10.0, 10.0, 10.0, 10.0], 2: [50.0, 30.0, 10.0, 10.0], 3: None, 4: None})


def test_a_perfect_detector_scores_one():
    m = coco_metrics(GT, [det(1, [10, 10, 10, 10], 0.9), det(2, [50, 30, 10, 10], 0.8)])
    assert m["map50"] == 1.0
    assert m["map50_95"] == 1.0
    assert m["ar100"] == 1.0
    assert (m["n_images"], m["n_targets"], m["n_detections"]) == (4, 2, 2)


def test_iou_of_exactly_0_6_passes_three_of_ten_thresholds():
    # Each box shifted right by 2.5 px: overlap 7.5 x 10 = 75, union 100 + 100 - 75 = 125, IoU = 75/125 = 0.6
    # exactly. IoU >= t holds for t = 0.50, 0.55, 0.60 (AP 1 each) and fails for 0.65 ... 0.95 (AP 0):
    # mAP@0.5 = 1, mAP@0.5:0.95 = (1 + 1 + 1 + 7 * 0) / 10 = 0.3 (to rounding: COCO sums 101 floats per AP).
    m = coco_metrics(GT, [det(1, [12.5, 10, 10, 10], 0.9), det(2, [52.5, 30, 10, 10], 0.8)])
    assert m["map50"] == 1.0
    assert m["map50_95"] == pytest.approx(0.3, abs=1e-12)
    assert m["map75"] == 0.0


def test_iou_just_below_0_6_passes_two_thresholds():
    # shifted by 2.6 px: IoU = 74 / 126 = 0.587 < 0.60: only t = 0.50 and 0.55 -> 2 / 10 = 0.2
    m = coco_metrics(GT, [det(1, [12.6, 10, 10, 10], 0.9), det(2, [52.6, 30, 10, 10], 0.8)])
    assert m["map50_95"] == pytest.approx(0.2, abs=1e-12)


def test_a_detector_that_finds_nothing_scores_zero():
    m = coco_metrics(GT, [])
    assert m["map50"] == 0.0
    assert m["map50_95"] == 0.0
    assert m["n_detections"] == 0


def test_a_false_positive_ranked_first_costs_a_third_of_the_precision():
    # Ranked by score: FP on empty image 3 (0.95), TP (0.9), TP (0.8). Precision after each: 0, 1/2, 2/3;
    # recall: 0, 1/2, 1. Interpolated precision (best at recall >= r) is 2/3 for every r in [0, 1]: AP = 2/3
    # at every IoU threshold (the TPs are exact), so mAP@0.5 = mAP@0.5:0.95 = 2/3.
    m = coco_metrics(GT, [det(3, [0, 0, 10, 10], 0.95), det(1, [10, 10, 10, 10], 0.9), det(2, [50, 30, 10, 10], 0.8)])
    assert m["map50"] == pytest.approx(2 / 3, abs=1e-12)
    assert m["map50_95"] == pytest.approx(2 / 3, abs=1e-12)


def test_a_false_positive_between_the_hits_costs_the_upper_half_of_recall():
    # Ranked: TP (0.9), FP on empty image 4 (0.85), TP (0.8). Precision 1, 1/2, 2/3 at recall 1/2, 1/2, 1.
    # Interpolated: 1 for r <= 0.5 (51 recall points 0.00..0.50), 2/3 for r in (0.5, 1] (50 points):
    # AP = (51 * 1 + 50 * 2/3) / 101 = 253 / 303 = 0.83498...
    m = coco_metrics(GT, [det(1, [10, 10, 10, 10], 0.9), det(4, [5, 5, 8, 8], 0.85), det(2, [50, 30, 10, 10], 0.8)])
    assert m["map50"] == pytest.approx(253 / 303, abs=1e-12)


def test_a_false_positive_ranked_last_costs_nothing():
    # TP, TP, then the FP: recall 1 is reached at precision 1 before the FP: AP = 1
    m = coco_metrics(GT, [det(1, [10, 10, 10, 10], 0.9), det(2, [50, 30, 10, 10], 0.8), det(3, [0, 0, 9, 9], 0.1)])
    assert m["map50"] == 1.0


def test_area_buckets_are_cut_for_128x72_frames():
    # 7x7 = 49 px^2 < 8x8 = 64: "small"; 10x10 = 100: "medium" (64 <= a < 576); nothing reaches 24x24 = 576
    gt = gt_of({1: [0.0, 0.0, 7.0, 7.0], 2: [50.0, 30.0, 10.0, 10.0]})
    m = coco_metrics(gt, [det(1, [0, 0, 7, 7], 0.9)])  # finds the small one only
    assert AREA_RANGES["small"] == (0.0, 64.0) and AREA_RANGES["medium"] == (64.0, 576.0)
    assert m["map50_95_small"] == pytest.approx(1.0, abs=1e-12)
    assert m["map50_95_medium"] == 0.0
    assert m["map50_95_large"] is None  # COCO's -1: no ground truth of that size


def test_pycocotools_prints_nothing(capsys):
    coco_metrics(GT, [det(1, [10, 10, 10, 10], 0.9)])
    coco_metrics(GT, [])
    assert capsys.readouterr().out == ""


# ------------------------------------------------------------------ a split on disk and any Detector
def write_split(root: Path, boxes: dict[int, list[float] | None], *, split: str = "test",
                manifest: dict | None = None) -> Path:
    """A dataset folder with one split: RGB PNGs whose pixel (0, 0) holds the image id (what FakeDetector reads),
    depth PNGs of code 100 everywhere, and the COCO file."""
    for kind in ("rgb", "depth"):
        (root / kind / "images" / split).mkdir(parents=True, exist_ok=True)
    for i in boxes:
        rgb = np.zeros((H, W, 3), np.uint8)
        rgb[0, 0, 0] = i
        cv2.imwrite(str(root / "rgb" / "images" / split / f"{i:06d}.png"), rgb[..., ::-1])
        cv2.imwrite(str(root / "depth" / "images" / split / f"{i:06d}.png"), np.full((H, W), 100, np.uint8))
    (root / "annotations").mkdir(exist_ok=True)
    (root / "annotations" / f"{split}.json").write_text(json.dumps(gt_of(boxes)))
    m = {"format": "ldvrl-detect-dataset v1", "classes": ["target"], "image_size": [W, H],
         "inputs": ["rgb", "depth"], "max_depth_m": 20.0}
    m.update(manifest or {})
    (root / "manifest.json").write_text(json.dumps(m))
    return root


class FakeDetector(Detector):
    """Answers from a table: image id (read from pixel (0, 0) of the red channel) -> its detections."""

    name = "fake"
    input_kind = InputKind.RGB

    def __init__(self, table: dict[int, list[Detection]]) -> None:
        self.table = table
        self.seen: list[int] = []

    def detect_all(self, frame: np.ndarray) -> list[Detection]:
        assert frame.dtype == np.uint8 and frame.shape == (H, W, 3)
        i = int(frame[0, 0, 0])  # red channel: the PNG's BGR order was undone by the reader
        self.seen.append(i)
        return self.table.get(i, [])

    def detect(self, frame: np.ndarray) -> Detection | None:
        d = self.detect_all(frame)
        return d[0] if d else None


def test_evaluate_detector_reads_every_image_and_scores_its_boxes(tmp_path):
    root = write_split(tmp_path, {1: [10.0, 10.0, 10.0, 10.0], 2: [50.0, 30.0, 10.0, 10.0], 3: None})
    fake = FakeDetector({1: [Detection(12.5, 10, 22.5, 20, 0.9)], 2: [Detection(52.5, 30, 62.5, 40, 0.8)]})
    m = evaluate_detector(fake, load_split(root, "test", "rgb"))
    assert sorted(fake.seen) == [1, 2, 3]  # the red channel came back as red: RGB, not BGR
    assert (m["map50"], m["split"], m["input"], m["n_images"]) == (1.0, "test", "rgb", 3)
    assert m["map50_95"] == pytest.approx(0.3, abs=1e-12)  # IoU 0.6 each, as above


def test_only_detect_is_used_when_there_is_no_detect_all(tmp_path):
    root = write_split(tmp_path, {1: [10.0, 10.0, 10.0, 10.0]})

    class One(Detector):
        input_kind = InputKind.RGB

        def detect(self, frame: np.ndarray) -> Detection | None:
            return Detection(10, 10, 20, 20, 0.5)

    assert evaluate_detector(One(), load_split(root, "test", "rgb"))["map50"] == pytest.approx(1.0, abs=1e-12)


def test_depth_frames_are_decoded_to_metres(tmp_path):
    root = write_split(tmp_path, {1: None}, manifest={"max_depth_m": 10.0})
    frame = load_split(root, "test", "depth").read_frame({"file_name": "000001.png"})
    # code 100 over a 10 m range: 100 / 255 * 10 = 3.92157 m
    assert frame.dtype == np.float32 and frame.shape == (H, W)
    assert float(frame[5, 5]) == pytest.approx(100 / 255 * 10.0, rel=1e-6)


def test_a_detector_of_the_other_kind_is_refused(tmp_path):
    root = write_split(tmp_path, {1: None})
    with pytest.raises(ValueError, match="reads rgb frames but the split's images are depth"):
        evaluate_detector(FakeDetector({}), load_split(root, "test", "depth"))


def test_a_class_count_that_is_not_the_datasets_is_refused():
    class Layout:
        classes = 80

    fake = FakeDetector({})
    fake.layout = Layout()  # type: ignore[attr-defined]
    with pytest.raises(ValueError, match=r"^the model has 80 classes \(its cfg\) but the dataset has 1 \(target\)"):
        check_model_classes(fake, ("target",))
    Layout.classes = 1
    check_model_classes(fake, ("target",))  # 1 == 1: no error


# ------------------------------------------------------------------ bad datasets, one clear line each
def test_unknown_split_and_kind(tmp_path):
    root = write_split(tmp_path, {1: None})
    with pytest.raises(ValueError, match=r"^unknown split 'dev'; choose from train, val, test$"):
        load_split(root, "dev")
    with pytest.raises(ValueError, match=r"^unknown input kind 'seg'; choose from depth, rgb$"):
        load_split(root, "test", "seg")


def test_missing_and_empty_folders(tmp_path):
    # the manifest checks are the training reader's (ldvrl_bench.yolo.data.read_manifest): one set of messages
    with pytest.raises(ValueError, match=r"^--data .*nope is not a folder \(make one with `ldvrl-bench dataset detect"):
        load_split(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match=r"empty is not a detection dataset: it has no manifest.json"):
        load_split(tmp_path / "empty")


@pytest.mark.parametrize("text, match", [
    ("{not json", "manifest.json is not valid JSON"),
    ('{"format": "something else"}', "format 'something else', expected 'ldvrl-detect-dataset v1'"),
    ("[1, 2]", "format 'list'"),
    ('{"format": "ldvrl-detect-dataset v1", "classes": ["target"]}',
     "is not a usable detection dataset: manifest.json lacks or garbles 'image_size'"),
    ('{"format": "ldvrl-detect-dataset v1", "classes": [], "image_size": [128, 72], "inputs": ["rgb"]}',
     "'classes' must be a non-empty list of names"),
])
def test_malformed_manifests(tmp_path, text, match):
    root = write_split(tmp_path, {1: None})
    (root / "manifest.json").write_text(text)
    with pytest.raises(ValueError, match=match):
        load_split(root, "test", "rgb")


def test_a_kind_the_dataset_lacks(tmp_path):
    root = write_split(tmp_path, {1: None}, manifest={"inputs": ["depth"]})
    with pytest.raises(ValueError, match=r"has no rgb images \(it has depth\)"):
        load_split(root, "test", "rgb")


def test_missing_or_broken_annotations(tmp_path):
    root = write_split(tmp_path, {1: None})
    with pytest.raises(ValueError, match=r"annotations/val.json is missing"):
        load_split(root, "val", "rgb")
    (root / "annotations" / "test.json").write_text("{")
    with pytest.raises(ValueError, match=r"annotations/test.json is not JSON"):
        load_split(root, "test", "rgb")
    (root / "annotations" / "test.json").write_text('{"images": []}')
    with pytest.raises(ValueError, match="needs lists 'images', 'annotations' and 'categories'"):
        load_split(root, "test", "rgb")


@pytest.mark.parametrize("bbox, ok", [
    ([0.0, 0.0, 128.0, 72.0], True),     # the whole image: x + w = 128 = W, y + h = 72 = H
    ([0.0, 0.0, 128.5, 72.0], False),    # half a pixel past the right edge
    ([0.0, 0.0, 128.0, 72.5], False),    # past the bottom
    ([-0.5, 0.0, 10.0, 10.0], False),    # left of the image
    ([5.0, 5.0, 0.0, 10.0], False),      # empty
])
def test_a_box_outside_the_image(tmp_path, bbox, ok):
    root = write_split(tmp_path, {1: bbox})
    if ok:
        assert load_split(root, "test", "rgb").gt["annotations"][0]["bbox"] == bbox
    else:
        with pytest.raises(ValueError, match=r"annotation 1 box .* lies outside its 128x72 image \(or is empty\)"):
            load_split(root, "test", "rgb")


def test_a_category_the_manifest_does_not_have(tmp_path):
    root = write_split(tmp_path, {1: [1.0, 1.0, 5.0, 5.0]})
    gt = json.loads((root / "annotations" / "test.json").read_text())
    gt["annotations"][0]["category_id"] = 2
    (root / "annotations" / "test.json").write_text(json.dumps(gt))
    with pytest.raises(ValueError, match=r"annotation 1 has category 2, but the dataset has 1 class\(es\)"):
        load_split(root, "test", "rgb")
    gt["categories"].append({"id": 2, "name": "other"})
    (root / "annotations" / "test.json").write_text(json.dumps(gt))
    with pytest.raises(ValueError, match=r"categories \[1, 2\] disagree with the manifest's 1 class\(es\)"):
        load_split(root, "test", "rgb")


def test_an_image_of_another_size_or_a_missing_png(tmp_path):
    root = write_split(tmp_path, {1: None, 2: None})
    (root / "rgb" / "images" / "test" / "000002.png").unlink()
    split = load_split(root, "test", "rgb")
    with pytest.raises(ValueError, match=r"000002.png is missing or not a readable PNG"):
        evaluate_detector(FakeDetector({}), split)
    cv2.imwrite(str(root / "rgb" / "images" / "test" / "000002.png"), np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(ValueError, match=r"000002.png is uint8 \(10, 10, 3\), expected uint8 \(72, 128, 3\)"):
        evaluate_detector(FakeDetector({}), split)


def test_scores_per_frame_source(tmp_path):
    root = write_split(tmp_path, {1: [10.0, 10.0, 10.0, 10.0], 2: [50.0, 30.0, 10.0, 10.0], 3: None})
    ann = root / "annotations" / "test.json"
    gt = json.loads(ann.read_text())
    for im, src in zip(gt["images"], ("random_pose", "servo_flight", "servo_flight"), strict=True):
        im["source"] = src
    ann.write_text(json.dumps(gt))
    fake = FakeDetector({1: [Detection(10, 10, 20, 20, 0.9)]})  # finds image 1's target, misses image 2's
    m = evaluate_detector(fake, load_split(root, "test", "rgb"))
    # all images: one TP of two targets: precision 1 up to recall 0.5 (51 of the 101 recall points), then
    # nothing: AP = 51 / 101
    assert m["map50"] == pytest.approx(51 / 101, abs=1e-12)
    assert m["by_source"]["random_pose"]["map50"] == pytest.approx(1.0, abs=1e-12)
    assert m["by_source"]["servo_flight"]["map50"] == 0.0
    assert (m["by_source"]["servo_flight"]["n_images"], m["by_source"]["servo_flight"]["n_targets"]) == (2, 1)


def test_no_source_keys_no_breakdown(tmp_path):
    root = write_split(tmp_path, {1: None})
    assert evaluate_detector(FakeDetector({}), load_split(root, "test", "rgb"))["by_source"] == {}
