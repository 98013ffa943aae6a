"""k-means anchors with the IoU distance."""

from __future__ import annotations

import numpy as np
import pytest

from ldvrl_bench.yolo.anchors import format_anchors, kmeans_anchors, mean_best_iou, shape_iou


def test_shape_iou_by_hand():
    # (4,4) vs (2,8): inter min(4,2) * min(4,8) = 8, union 16 + 16 - 8 = 24 -> 1/3; vs itself 1
    np.testing.assert_allclose(shape_iou(np.array([[4.0, 4.0]]), np.array([[2.0, 8.0], [4.0, 4.0]])), [[1 / 3, 1.0]])


def test_two_clusters_give_their_shapes_sorted_by_area():
    wh = np.array([[20, 10]] * 5 + [[21, 10]] + [[4, 4]] * 7 + [[4, 5]], dtype=float)
    # medians: (4, 4) of eight boxes (seven 4x4, one 4x5) and (20, 10) of six (five 20x10, one 21x10)
    a = kmeans_anchors(wh, 2, seed=0)
    np.testing.assert_array_equal(a, [[4, 4], [20, 10]])
    np.testing.assert_array_equal(kmeans_anchors(wh, 2, seed=5), a)  # any seed finds these two clusters


def test_same_seed_same_anchors_and_fit_reported():
    rng = np.random.default_rng(0)
    wh = rng.uniform(3, 40, size=(200, 2))
    a = kmeans_anchors(wh, 6, seed=1)
    np.testing.assert_array_equal(a, kmeans_anchors(wh, 6, seed=1))
    areas = a[:, 0] * a[:, 1]
    assert np.all(np.diff(areas) >= 0)
    assert mean_best_iou(wh, a) > mean_best_iou(wh, a[:1])  # six anchors fit better than one


def test_errors_and_format():
    with pytest.raises(ValueError, match="at least 3 distinct"):
        kmeans_anchors(np.array([[4.0, 4.0], [4.0, 4.0], [5.0, 5.0]]), 3, seed=0)
    with pytest.raises(ValueError, match="> 0"):
        kmeans_anchors(np.array([[0.0, 4.0], [4.0, 4.0]]), 1, seed=0)
    assert format_anchors(np.array([[2.4, 3.6], [0.2, 11.5]])) == "2,4,  1,12"
