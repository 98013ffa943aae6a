"""Label assignment: YOLOv4's iou_thresh rule, by hand."""

from __future__ import annotations

import numpy as np

from ldvrl_bench.yolo.targets import IOU_THRESH, assign
from ldvrl_runtime.detectors.yolo_layout import AnchorHead

# 128x96 input: head 0 stride 32 (grid 4x3), head 1 stride 16 (grid 8x6)
HEADS = (AnchorHead(np.array([[30, 30], [60, 60], [90, 90]], np.float32), 1, 1.05, 32),
         AnchorHead(np.array([[5, 5], [10, 10], [20, 20]], np.float32), 1, 1.05, 16))


def _box(cx: float, cy: float, w: float, h: float, cls: int = 0) -> np.ndarray:
    return np.array([[cls, cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2]], np.float32)


def test_best_anchor_plus_those_above_iou_thresh():
    # GT 12x12. Shape IoU with 5x5: 25/144 = 0.174; 10x10: 100/144 = 0.694 (best); 20x20: 144/400 = 0.36;
    # 30x30: 144/900 = 0.16; 60, 90: smaller. Above 0.213: 10x10 and 20x20, both in head 1.
    # Centre (40, 20): head 1 cell gx = floor(40/16) = 2, gy = floor(20/16) = 1.
    t = assign([_box(40, 20, 12, 12)], HEADS, 128, 96)
    assert IOU_THRESH == 0.213
    assert len(t[0]) == 0
    assert t[1].anchor.tolist() == [1, 2] and t[1].gx.tolist() == [2, 2] and t[1].gy.tolist() == [1, 1]
    np.testing.assert_array_equal(t[1].box, [[34, 14, 46, 26], [34, 14, 46, 26]])


def test_only_the_best_when_nothing_else_passes():
    # GT 90x90 -> 90x90 anchor IoU 1 (best); 60x60: 3600/8100 = 0.444 > 0.213 also; 30x30: 900/8100 = 0.111.
    # Centre (64, 48): head 0 gx = 64/32 = 2 exactly (cell edges belong to the cell on the right), gy = 48/32 = 1.
    t = assign([_box(64, 48, 90, 90)], HEADS, 128, 96)
    assert t[0].anchor.tolist() == [1, 2] and t[0].gx.tolist() == [2, 2] and t[0].gy.tolist() == [1, 1]
    assert len(t[1]) == 0
    t = assign([_box(64, 48, 90, 90)], HEADS, 128, 96, iou_thresh=0.5)  # 0.444 no longer passes
    assert t[0].anchor.tolist() == [2]


def test_centre_on_the_last_edge_is_clipped_into_the_grid():
    # a 10x10 box cut at the right edge: centre x = 128 would be cell 8 of 8 -> clipped to 7; y 95.9 -> 5
    b = np.array([[0, 123, 90.9, 133, 100.9]], np.float32)
    t = assign([b], HEADS, 128, 96, iou_thresh=1.0)
    assert t[1].anchor.tolist() == [1] and t[1].gx.tolist() == [7] and t[1].gy.tolist() == [5]


def test_images_are_kept_apart_and_the_later_gt_wins_a_shared_slot():
    two = np.concatenate([_box(40, 20, 10, 10, cls=0), _box(41, 21, 10, 10, cls=0)])
    t = assign([np.zeros((0, 5), np.float32), two], HEADS, 128, 96, iou_thresh=1.0)
    assert t[1].image.tolist() == [1]  # one slot (image 1, anchor 1, cell (2, 1)) ...
    np.testing.assert_array_equal(t[1].box, [[36, 16, 46, 26]])  # ... taken by the later GT


def test_empty_and_degenerate_boxes_assign_nothing():
    t = assign([np.zeros((0, 5), np.float32), np.array([[0, 5, 5, 5, 9]], np.float32)], HEADS, 128, 96)
    assert len(t[0]) == 0 and len(t[1]) == 0
