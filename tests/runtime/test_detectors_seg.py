"""SegMaskDetector: the box of the target's pixels (paper section 4.6 / Appendix A)."""

from pathlib import Path

import numpy as np
import pytest

from ldvrl_runtime.detectors import Detection, InputKind, SegMaskDetector, detection_to_box
from ldvrl_runtime.frames import NO_BOX

SAMPLE = Path(__file__).resolve().parents[2] / "datasets" / "sim_sample.npz"


def _mask(h: int = 72, w: int = 128) -> np.ndarray:
    return np.zeros((h, w), dtype=np.int32)


def test_single_blob_box_is_pixel_edge_with_exclusive_x2():
    m = _mask()
    m[10:20, 30:45] = 5  # rows 10..19, cols 30..44
    det = SegMaskDetector(target_id=5).detect(m)
    assert det == Detection(30.0, 10.0, 45.0, 20.0, 1.0)
    assert det.width == 15 and det.height == 10


def test_single_pixel_target():
    m = _mask()
    m[71, 127] = 3
    det = SegMaskDetector(target_id=3).detect(m)
    assert (det.x1, det.y1, det.x2, det.y2) == (127.0, 71.0, 128.0, 72.0)


def test_empty_mask_gives_none_and_no_box():
    det = SegMaskDetector(target_id=5).detect(_mask())
    assert det is None
    np.testing.assert_array_equal(detection_to_box(det), NO_BOX)


def test_other_ids_are_ignored():
    m = _mask()
    m[:, :] = 1
    m[5:8, 5:9] = 2
    assert SegMaskDetector(target_id=3).detect(m) is None
    assert SegMaskDetector(target_id=2).detect(m) == Detection(5.0, 5.0, 9.0, 8.0, 1.0)


def test_split_target_union_vs_largest_blob():
    m = _mask()
    m[10:14, 10:14] = 9   # 16 px
    m[40:60, 80:100] = 9  # 400 px, the larger blob
    union = SegMaskDetector(target_id=9, blobs="union").detect(m)
    largest = SegMaskDetector(target_id=9, blobs="largest").detect(m)
    assert union == Detection(10.0, 10.0, 100.0, 60.0, 1.0)
    assert largest == Detection(80.0, 40.0, 100.0, 60.0, 1.0)


def test_diagonal_pixels_are_one_blob_with_8_connectivity():
    m = _mask()
    m[10, 10] = m[11, 11] = m[12, 12] = 4
    m[50, 50] = 4
    det = SegMaskDetector(target_id=4, blobs="largest").detect(m)
    assert det == Detection(10.0, 10.0, 13.0, 13.0, 1.0)


def test_min_pixels_treats_small_targets_as_not_visible():
    m = _mask()
    m[0:2, 0:2] = 1  # 4 px
    assert SegMaskDetector(target_id=1, min_pixels=5).detect(m) is None
    assert SegMaskDetector(target_id=1, min_pixels=4).detect(m) is not None
    assert SegMaskDetector(target_id=1, min_pixels=5, blobs="largest").detect(m) is None


def test_colour_mask_mode():
    m = np.zeros((72, 128, 3), dtype=np.uint8)
    m[20:30, 40:50] = (255, 0, 128)
    m[0:5, 0:5] = (255, 0, 127)  # one channel off: not the target
    det = SegMaskDetector(target_color=(255, 0, 128)).detect(m)
    assert det == Detection(40.0, 20.0, 50.0, 30.0, 1.0)


@pytest.mark.parametrize("frame, match", [
    (np.zeros((72, 128), dtype=np.float32), "integer id mask"),
    (np.zeros((72, 128, 3), dtype=np.int32), "integer id mask"),
    (np.zeros((128,), dtype=np.int32), "integer id mask"),
])
def test_id_mode_rejects_wrong_dtype_or_shape(frame, match):
    with pytest.raises(ValueError, match=match):
        SegMaskDetector(target_id=1).detect(frame)


@pytest.mark.parametrize("frame", [
    np.zeros((72, 128), dtype=np.uint8),
    np.zeros((72, 128, 4), dtype=np.uint8),
    np.zeros((72, 128, 3), dtype=np.uint16),
])
def test_colour_mode_rejects_wrong_dtype_or_shape(frame):
    with pytest.raises(ValueError, match="uint8 colour mask"):
        SegMaskDetector(target_color=(1, 2, 3)).detect(frame)


@pytest.mark.parametrize("kwargs, match", [
    ({}, "exactly one"),
    ({"target_id": 1, "target_color": (1, 2, 3)}, "exactly one"),
    ({"target_id": 1, "blobs": "smallest"}, "blobs"),
    ({"target_id": 1, "min_pixels": 0}, "min_pixels"),
])
def test_constructor_validates(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SegMaskDetector(**kwargs)


def test_describe_and_input_kind():
    d = SegMaskDetector(target_id=1, blobs="largest")
    assert d.input_kind is InputKind.SEGMENTATION
    assert d.describe() == {"name": "seg", "input_kind": "segmentation", "blobs": "largest", "min_pixels": 1}


def test_agrees_with_the_simulator_boxes_on_the_recorded_sample():
    if not SAMPLE.is_file():
        pytest.skip("no recorded sample (ldvrl-bench dataset record)")
    with np.load(SAMPLE) as z:
        seg, boxes, ids = z["seg"], z["bounding_box"], z["target_id"]
    for mask, box, tid in zip(seg, boxes, ids, strict=True):
        np.testing.assert_array_equal(detection_to_box(SegMaskDetector(target_id=int(tid)).detect(mask)), box)
