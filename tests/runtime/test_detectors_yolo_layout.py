"""The YOLO layout (heads, anchors, strides, sizes) and its validation: exact messages at each boundary.

Named test_detectors_yolo_layout.py so that the mutation selection's ``tests/runtime/test_detectors_yolo*.py``
glob picks it up."""

import re

import numpy as np
import pytest

from ldvrl_runtime.detectors.yolo_layout import AnchorHead, YoloLayout, check_net_size, parse_size


def _head(anchors=((10.0, 14.0),), classes=1, scale=1.0, stride=32) -> AnchorHead:
    return AnchorHead(np.asarray(anchors, np.float32).reshape(-1, 2), classes, scale, stride)


def _layout(*heads: AnchorHead, channels=1, size=(128, 96), source="net.cfg") -> YoloLayout:
    return YoloLayout(tuple(heads) or (_head(),), channels, size, source)


def test_net_size_is_accepted_at_exactly_the_multiple_and_names_the_bad_side():
    check_net_size(32, 32)  # == multiple: the smallest valid size
    check_net_size(16, 48, 16)
    with pytest.raises(ValueError, match=r"^network width must be an integer >= 32, got 0$"):
        check_net_size(0, 64)
    with pytest.raises(ValueError, match=r"^network height must be an integer >= 32, got 31$"):
        check_net_size(64, 31)
    with pytest.raises(ValueError, match=r"^network height must be an integer >= 32, got True$"):
        check_net_size(64, True)
    with pytest.raises(ValueError, match=r"^network width must be an integer >= 32, got 64\.0$"):
        check_net_size(64.0, 64)  # type: ignore[arg-type]
    # 100 // 32 = 3: the neighbours are 96 and 128
    with pytest.raises(ValueError, match=r"^network height 100 is not a multiple of 32 \(YOLO downsamples by "
                                         r"32\); use 96 or 128$"):
        check_net_size(64, 100)


def test_parse_size_accepts_x_star_and_upper_case_and_names_bad_text():
    assert parse_size("128x96") == (128, 96)
    assert parse_size("160*64") == (160, 64)
    assert parse_size("64X32") == (64, 32)
    for bad in ("128", "128x96x32", "axb", "128-96"):
        with pytest.raises(ValueError, match=r"^size must look like WIDTHxHEIGHT \(e\.g\. 128x96\), got "
                                             + re.escape(repr(bad)) + "$"):
            parse_size(bad)


def test_layout_validation_messages_name_the_source_and_the_bad_value():
    with pytest.raises(ValueError, match=r"^net\.cfg: a YOLO layout needs at least one head$"):
        YoloLayout((), 1, (64, 64), "net.cfg")
    with pytest.raises(ValueError, match=r"^net\.cfg: heads disagree on classes: \[1, 3\]$"):
        _layout(_head(classes=3), _head(classes=1))
    with pytest.raises(ValueError, match=r"^net\.cfg: anchors must be \(A, 2\) with A >= 1, got \(0, 2\)$"):
        _layout(AnchorHead(np.zeros((0, 2), np.float32), 1, 1.0, 32))
    with pytest.raises(ValueError, match=r"^net\.cfg: anchors must be \(A, 2\) with A >= 1, got \(2, 3\)$"):
        _layout(AnchorHead(np.zeros((2, 3), np.float32), 1, 1.0, 32))
    with pytest.raises(ValueError, match=r"^net\.cfg: anchors must be \(A, 2\) with A >= 1, got \(4,\)$"):
        _layout(AnchorHead(np.zeros(4, np.float32), 1, 1.0, 32))
    with pytest.raises(ValueError, match=r"^net\.cfg: head stride and classes must be >= 1, got stride 0, "
                                         r"classes 1$"):
        _layout(_head(stride=0))
    with pytest.raises(ValueError, match=r"^net\.cfg: head stride and classes must be >= 1, got stride 32, "
                                         r"classes 0$"):
        _layout(_head(classes=0))
    with pytest.raises(ValueError, match=r"^net\.cfg: a YOLO detector needs a 1-channel \(depth\) or 3-channel "
                                         r"\(RGB\) network, got 2$"):
        _layout(channels=2)


def test_stride_one_is_a_valid_head_and_sets_the_size_multiple():
    lay = _layout(_head(stride=1), size=(33, 7))  # max stride 1: any size >= 1 is fine
    assert lay.max_stride == 1 and lay.default_size == (33, 7)
    lay.check_size(5, 3)


def test_check_size_uses_the_largest_stride_for_both_sides():
    lay = _layout(_head(stride=8), _head(stride=16), size=(64, 48))
    assert lay.max_stride == 16
    lay.check_size(16, 32)
    with pytest.raises(ValueError, match=r"^network height 40 is not a multiple of 16 \(YOLO downsamples by "
                                         r"16\); use 32 or 48$"):
        lay.check_size(32, 40)
    with pytest.raises(ValueError, match=r"^network width must be an integer >= 16, got 8$"):
        lay.check_size(8, 32)


def test_from_anchors_builds_float32_heads_with_scale_one_by_default():
    lay = YoloLayout.from_anchors([[(10, 14), (23, 27)], [(37, 58)]], [16, 32], classes=2, channels=3,
                                  default_size=(96, 64))
    assert lay.source == "<anchors>"
    assert [h.stride for h in lay.heads] == [16, 32] and [h.scale_x_y for h in lay.heads] == [1.0, 1.0]
    a = lay.heads[0].anchors
    assert a.dtype == np.float32 and a.shape == (2, 2)
    np.testing.assert_array_equal(a, [[10, 14], [23, 27]])
    assert lay.heads[1].anchors.shape == (1, 2)
    # 2 anchors * (5 + 2 classes) = 14 channels; 1 * 7 = 7
    assert [h.channels for h in lay.heads] == [14, 7] and lay.classes == 2 and lay.channels == 3
    scaled = YoloLayout.from_anchors([[(1, 2)], [(3, 4)]], [16, 32], 1, 1, (64, 64), scale_x_y=[1.2, 1.05])
    assert [h.scale_x_y for h in scaled.heads] == [1.2, 1.05]


def test_from_anchors_needs_one_entry_per_head():
    msg = r"^m\.onnx: anchors, strides and scale_x_y need one entry per head$"
    with pytest.raises(ValueError, match=msg):
        YoloLayout.from_anchors([[(1, 2)]], [16, 32], 1, 1, (64, 64), source="m.onnx")
    with pytest.raises(ValueError, match=msg):
        YoloLayout.from_anchors([[(1, 2)], [(3, 4)]], [16, 32], 1, 1, (64, 64), scale_x_y=[1.0], source="m.onnx")
    with pytest.raises(ValueError, match=msg):
        YoloLayout.from_anchors([[(1, 2)], [(3, 4)]], [16, 32], 1, 1, (64, 64), scale_x_y=[1.0, 1.0, 1.0],
                                source="m.onnx")
