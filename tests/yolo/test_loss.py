"""The YOLO loss: CIoU by hand, the decode, and the parts that must be exactly zero."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ldvrl_bench.yolo.loss import LossGains, ciou, decode_head, yolo_loss
from ldvrl_bench.yolo.targets import assign
from ldvrl_runtime.detectors.yolo import head_candidates
from ldvrl_runtime.detectors.yolo_layout import AnchorHead

LN2 = math.log(2.0)


def _t(*rows: tuple[float, ...]) -> torch.Tensor:
    return torch.tensor(rows, dtype=torch.float32)


def test_ciou_of_offset_squares():
    # (0,0,2,2) vs (1,1,3,3): inter 1, union 4 + 4 - 1 = 7 -> IoU 1/7; centres (1,1), (2,2): rho^2 = 2;
    # enclosing (0,0,3,3): c^2 = 9 + 9 = 18; same aspect -> v = 0.  CIoU = 1/7 - 2/18 = 2/63.
    assert float(ciou(_t((0, 0, 2, 2)), _t((1, 1, 3, 3)))[0]) == pytest.approx(2 / 63, abs=1e-6)


def test_ciou_with_aspect_term():
    # pred (0,0,4,2), gt (0,0,2,2): IoU 4/8 = 0.5; centres (2,1), (1,1): rho^2 = 1; c^2 = 16 + 4 = 20;
    # v = 4/pi^2 * (atan(2/2) - atan(4/2))^2 = 0.405285 * (0.785398 - 1.107149)^2 = 0.041957;
    # alpha = v / (1 - 0.5 + v) = 0.077418;  CIoU = 0.5 - 1/20 - 0.077418 * 0.041957 = 0.446752.
    assert float(ciou(_t((0, 0, 4, 2)), _t((0, 0, 2, 2)))[0]) == pytest.approx(0.446752, abs=2e-6)


def test_ciou_of_identical_boxes_is_one_and_of_far_boxes_below_zero():
    assert float(ciou(_t((3, 4, 13, 9)), _t((3, 4, 13, 9)))[0]) == pytest.approx(1.0, abs=1e-6)
    # disjoint: IoU 0; centres (1,1), (11,1): rho^2 = 100; enclosing (0,0,12,2): c^2 = 144 + 4 -> -100/148
    assert float(ciou(_t((0, 0, 2, 2)), _t((10, 0, 12, 2)))[0]) == pytest.approx(-100 / 148, abs=1e-6)


HEAD = AnchorHead(np.array([[10.0, 10.0]], dtype=np.float32), classes=1, scale_x_y=1.05, stride=16)


def test_decode_matches_the_runtime_decode():
    rng = np.random.default_rng(3)
    raw = rng.normal(0, 1.0, size=(1, 6, 2, 3)).astype(np.float32)  # 1 anchor x (5 + 1), grid 2 x 3 at 48x32
    boxes, obj, _ = decode_head(torch.from_numpy(raw), HEAD, 48, 32)
    want, _, _ = head_candidates(raw, HEAD, 48, 32, target_class=0, conf_threshold=0.0)
    # head_candidates lists cells row-major, as boxes.reshape(-1, 4) does for one anchor
    np.testing.assert_allclose(boxes.reshape(-1, 4).numpy(), want, atol=1e-5)


def test_zero_box_and_known_objectness_when_prediction_equals_gt():
    # One anchor 10x10, 32x32 input, stride 16 -> 2x2 grid. Raw zeros decode to 10x10 boxes at the cell centres
    # (8,8), (24,8), (8,24), (24,24). GT = (3,3,13,13): centre (8,8), cell (0,0), exactly the prediction there.
    raw = torch.zeros(1, 6, 2, 2, requires_grad=True)
    gt = np.array([[0, 3, 3, 13, 13]], dtype=np.float32)
    targets = assign([gt], (HEAD,), 32, 32)
    total, parts = yolo_loss([raw], targets, [torch.from_numpy(gt[:, 1:])], (HEAD,), 32, 32, LossGains())
    assert parts["box"] == pytest.approx(0.0, abs=1e-6)  # CIoU = 1
    # objectness logits 0: BCE = ln 2 for the positive (target 1) and for each of the 3 negatives (target 0)
    assert parts["obj"] == pytest.approx(4 * LN2, rel=1e-6)
    assert parts["cls"] == pytest.approx(LN2, rel=1e-6)  # class logit 0, target 1
    assert float(total.detach()) == pytest.approx(4 * LN2 + 0.5 * LN2, rel=1e-6)  # gains box 1, obj 1, cls 0.5


def test_no_gt_means_zero_box_and_class_loss():
    raw = torch.zeros(2, 6, 2, 2)
    targets = assign([np.zeros((0, 5), np.float32)] * 2, (HEAD,), 32, 32)
    _, parts = yolo_loss([raw], targets, [torch.zeros(0, 4)] * 2, (HEAD,), 32, 32)
    assert parts["box"] == 0.0 and parts["cls"] == 0.0
    assert parts["obj"] == pytest.approx(4 * LN2, rel=1e-6)  # per image: 4 negatives at ln 2


def test_ignore_rule_drops_objectness_of_a_negative_overlapping_the_gt():
    # Two anchors 10x10 and 11x11; with iou_thresh 1.0 only the best (10x10) is a positive. The 11x11
    # prediction in the same cell overlaps the GT with IoU 100/121 = 0.826 > 0.7 -> no objectness loss.
    # Counted: 8 predictions (2 anchors x 4 cells) - 1 ignored = 7 x ln 2.
    head = AnchorHead(np.array([[10.0, 10.0], [11.0, 11.0]], dtype=np.float32), 1, 1.05, 16)
    gt = np.array([[0, 3, 3, 13, 13]], dtype=np.float32)
    targets = assign([gt], (head,), 32, 32, iou_thresh=1.0)
    _, parts = yolo_loss([torch.zeros(1, 12, 2, 2)], targets, [torch.from_numpy(gt[:, 1:])], (head,), 32, 32)
    assert parts["obj"] == pytest.approx(7 * LN2, rel=1e-6)
    _, strict = yolo_loss([torch.zeros(1, 12, 2, 2)], targets, [torch.from_numpy(gt[:, 1:])], (head,), 32, 32,
                          LossGains(ignore_thresh=0.9))  # 0.826 < 0.9: counted again
    assert strict["obj"] == pytest.approx(8 * LN2, rel=1e-6)


def test_gradient_moves_the_box_towards_the_gt():
    raw = torch.zeros(1, 6, 2, 2, requires_grad=True)
    gt = np.array([[0, 4, 3, 14, 13]], dtype=np.float32)  # 1 px right of the prediction at cell (0,0)
    targets = assign([gt], (HEAD,), 32, 32)
    total, _ = yolo_loss([raw], targets, [torch.from_numpy(gt[:, 1:])], (HEAD,), 32, 32)
    total.backward()
    assert raw.grad is not None and float(raw.grad[0, 0, 0, 0]) < 0  # increasing tx moves the centre right
