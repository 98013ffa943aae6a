"""Anchors by k-means on box sizes with the IoU distance (YOLOv2's ``d = 1 - IoU(box, centroid)``).

Boxes and centroids are compared as (w, h) shapes sharing one corner, so the distance is about shape and
size only, as the label assignment (``ldvrl_bench.yolo.targets``) compares them. Euclidean k-means would
let large boxes dominate; the IoU distance weighs a 4 px error on a 6 px box as it deserves.
"""

from __future__ import annotations

import numpy as np


def shape_iou(wh: np.ndarray, centroids: np.ndarray) -> np.ndarray:
    """(N, 2) and (K, 2) widths/heights -> (N, K) IoU of the shapes aligned at one corner."""
    inter = np.minimum(wh[:, None, 0], centroids[None, :, 0]) * np.minimum(wh[:, None, 1], centroids[None, :, 1])
    union = wh[:, None, 0] * wh[:, None, 1] + centroids[None, :, 0] * centroids[None, :, 1] - inter
    return inter / union


def kmeans_anchors(wh: np.ndarray, k: int, seed: int, max_iter: int = 300) -> np.ndarray:
    """k anchors (K, 2), sorted by area, from box sizes ``wh`` (N, 2) in network pixels.

    Initialisation is k-means++ in the IoU distance (seeded); each iteration assigns every box to its
    nearest centroid (highest IoU) and moves each centroid to the median of its boxes (robust to outliers;
    as in the darknet authors' scripts). Stops when the assignment no longer changes.

    Args:
        wh: box widths and heights, all > 0.
        k: number of anchors (6 for YOLOv4-tiny).
        seed: seed of the initialisation.
        max_iter: iteration cap.

    Raises:
        ValueError: fewer than ``k`` distinct box shapes, or a non-positive size.
    """
    wh = np.asarray(wh, dtype=np.float64).reshape(-1, 2)
    if np.any(wh <= 0):
        raise ValueError("box widths and heights must be > 0 for k-means anchors")
    if len(np.unique(wh, axis=0)) < k:
        raise ValueError(f"k-means needs at least {k} distinct box shapes, got {len(np.unique(wh, axis=0))}")
    rng = np.random.default_rng(seed)
    cents = [wh[rng.integers(len(wh))]]
    for _ in range(1, k):
        d = 1.0 - shape_iou(wh, np.asarray(cents)).max(axis=1)
        p = d / d.sum()
        cents.append(wh[rng.choice(len(wh), p=p)])
    c = np.asarray(cents)
    assign = np.full(len(wh), -1)
    for _ in range(max_iter):
        new = shape_iou(wh, c).argmax(axis=1)
        if np.array_equal(new, assign):
            break
        assign = new
        for j in range(k):
            members = wh[assign == j]
            if len(members):
                c[j] = np.median(members, axis=0)
    return c[np.argsort(c[:, 0] * c[:, 1])]


def mean_best_iou(wh: np.ndarray, anchors: np.ndarray) -> float:
    """The mean over boxes of the best anchor's shape IoU (the fit k-means maximises, to report)."""
    return float(shape_iou(np.asarray(wh, dtype=np.float64), np.asarray(anchors, dtype=np.float64)).max(axis=1).mean())


def format_anchors(anchors: np.ndarray) -> str:
    """Darknet's ``anchors=`` text: whole pixels, at least 1, ``"w,h,  w,h, ..."``."""
    return ",  ".join(f"{max(1, round(w))},{max(1, round(h))}" for w, h in np.asarray(anchors))
