"""Label assignment: which prediction (head, anchor, cell) learns which ground-truth box.

YOLOv4's rule (AlexeyAB darknet ``yolo_layer.c`` with ``iou_thresh``): compare the GT's shape (w, h)
with every anchor's shape (IoU with the corners aligned, ``ldvrl_bench.yolo.anchors.shape_iou``); the
best anchor, and every other anchor whose shape IoU exceeds ``iou_thresh`` (0.213 in the YOLOv4 cfg),
is responsible for the GT in the cell holding the GT's centre, in the head that anchor belongs to.
"Every anchor" here is the anchors of all heads (the heads' masks; with the trained cfgs' masks that
is all six). When two GTs claim the same (anchor, cell), the later one wins, as in darknet.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ldvrl_bench.yolo.anchors import shape_iou
from ldvrl_runtime.detectors.yolo_layout import AnchorHead

#: YOLOv4's ``iou_thresh``: extra anchors whose shape IoU with the GT exceeds this also learn it.
IOU_THRESH = 0.213


@dataclass
class HeadTargets:
    """The positives of one head.

    Attributes:
        image: (P,) image index in the batch.
        anchor: (P,) anchor index within the head.
        gy: (P,) grid row.
        gx: (P,) grid column.
        box: (P, 4) the GT box ``x1, y1, x2, y2`` in network pixels.
        cls: (P,) the GT class id.
    """

    image: np.ndarray
    anchor: np.ndarray
    gy: np.ndarray
    gx: np.ndarray
    box: np.ndarray
    cls: np.ndarray

    def __len__(self) -> int:
        return len(self.image)


def assign(boxes: list[np.ndarray], heads: tuple[AnchorHead, ...], net_w: int, net_h: int,
           iou_thresh: float = IOU_THRESH) -> list[HeadTargets]:
    """Assign every GT of a batch to its responsible predictions (rule in the module docstring).

    Args:
        boxes: per image a (k, 5) array ``cls, x1, y1, x2, y2`` in network pixels.
        heads: the network's heads (anchors in network pixels, strides).
        net_w: network input width.
        net_h: network input height.
        iou_thresh: shape IoU above which a non-best anchor also learns the GT.

    Returns:
        One HeadTargets per head.
    """
    all_anchors = np.concatenate([h.anchors for h in heads]).astype(np.float64)
    owner = np.concatenate([np.full(h.n_anchors, i) for i, h in enumerate(heads)])
    local = np.concatenate([np.arange(h.n_anchors) for h in heads])
    per_head: list[dict[tuple[int, int, int, int], tuple[np.ndarray, int]]] = [{} for _ in heads]
    for b, img_boxes in enumerate(boxes):
        for row in np.asarray(img_boxes, dtype=np.float64).reshape(-1, 5):
            cls, x1, y1, x2, y2 = row
            w, h = x2 - x1, y2 - y1
            if w <= 0 or h <= 0:
                continue
            ious = shape_iou(np.array([[w, h]]), all_anchors)[0]
            best = int(np.argmax(ious))
            chosen = [n for n in range(len(all_anchors)) if n == best or ious[n] > iou_thresh]
            cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
            for n in chosen:
                hi = int(owner[n])
                gh, gw = net_h // heads[hi].stride, net_w // heads[hi].stride
                gx = min(max(int(cx / net_w * gw), 0), gw - 1)
                gy = min(max(int(cy / net_h * gh), 0), gh - 1)
                per_head[hi][(b, int(local[n]), gy, gx)] = (np.array([x1, y1, x2, y2]), int(cls))
    out = []
    for d in per_head:
        keys = sorted(d)
        out.append(HeadTargets(
            image=np.array([k[0] for k in keys], dtype=np.int64),
            anchor=np.array([k[1] for k in keys], dtype=np.int64),
            gy=np.array([k[2] for k in keys], dtype=np.int64),
            gx=np.array([k[3] for k in keys], dtype=np.int64),
            box=np.array([d[k][0] for k in keys], dtype=np.float32).reshape(-1, 4),
            cls=np.array([d[k][1] for k in keys], dtype=np.int64)))
    return out
