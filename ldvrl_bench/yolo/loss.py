"""The YOLOv4 training loss: CIoU box loss + BCE objectness (with darknet's ignore rule) + BCE class.

Predictions are decoded exactly as the runtime decodes them (``ldvrl_runtime.detectors.yolo.
head_candidates``): centre ``(col + (sigmoid(tx) - 0.5) * scale_x_y + 0.5) * net_w / grid_w``, size
``exp(tw) * anchor_w``; so what the loss trains is what OpenCV, ONNX Runtime and the runtime's
postprocess read out of the same raw head tensors.

Per batch of B images (our formulation; sums over predictions, divided by B):

* box: ``box_gain * sum over positives of (1 - CIoU(pred, GT))`` (Zheng et al. 2020: IoU minus the
  normalised centre distance minus ``alpha * v``, the aspect-ratio term, with ``alpha`` not back-propagated);
* objectness: ``obj_gain * sum over all predictions of BCE(obj, target)``, target 1 at the positives
  (``ldvrl_bench.yolo.targets.assign``), 0 elsewhere, except that a negative whose decoded box overlaps a
  GT of its image with IoU > ``ignore_thresh`` (0.7, darknet's) is left out (no objectness loss);
* class: ``cls_gain * sum over positives of BCE(class logits, one-hot GT class)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch.nn import functional as F  # noqa: N812 - the usual alias

from ldvrl_bench.yolo.targets import HeadTargets
from ldvrl_runtime.detectors.yolo_layout import AnchorHead

#: Darknet's ``ignore_thresh``.
IGNORE_THRESH = 0.7
#: Cap of ``tw``/``th`` inside the loss (exp(4) = 55 x the anchor), so an early wild prediction cannot overflow.
MAX_LOG_WH = 4.0


@dataclass(frozen=True)
class LossGains:
    """Weights of the three loss parts.

    Attributes:
        box: CIoU box loss weight.
        obj: objectness BCE weight.
        cls: class BCE weight.
        ignore_thresh: IoU above which a negative prediction gets no objectness loss.
    """

    box: float = 1.0
    obj: float = 1.0
    cls: float = 0.5
    ignore_thresh: float = IGNORE_THRESH


def box_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(N, 4) x (M, 4) ``x1, y1, x2, y2`` -> (N, M) IoU."""
    lt = torch.maximum(a[:, None, :2], b[None, :, :2])
    rb = torch.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(-1)
    area_a = (a[:, 2:] - a[:, :2]).clamp(min=0).prod(-1)
    area_b = (b[:, 2:] - b[:, :2]).clamp(min=0).prod(-1)
    return inter / (area_a[:, None] + area_b[None, :] - inter + 1e-9)


def ciou(pred: torch.Tensor, gt: torch.Tensor, eps: float = 1e-9) -> torch.Tensor:
    """Complete IoU of paired boxes (N, 4) ``x1, y1, x2, y2`` -> (N,).

    ``CIoU = IoU - rho^2 / c^2 - alpha * v`` with ``rho`` the centre distance, ``c`` the diagonal of the
    smallest enclosing box, ``v = 4 / pi^2 * (atan(w_gt / h_gt) - atan(w / h))^2`` and ``alpha = v / (1 - IoU
    + v)`` (held constant in the gradient, as in the authors' code).
    """
    pw, ph = pred[:, 2] - pred[:, 0], pred[:, 3] - pred[:, 1]
    gw, gh = gt[:, 2] - gt[:, 0], gt[:, 3] - gt[:, 1]
    iw = (torch.minimum(pred[:, 2], gt[:, 2]) - torch.maximum(pred[:, 0], gt[:, 0])).clamp(min=0)
    ih = (torch.minimum(pred[:, 3], gt[:, 3]) - torch.maximum(pred[:, 1], gt[:, 1])).clamp(min=0)
    inter = iw * ih
    iou = inter / (pw * ph + gw * gh - inter + eps)
    cw = torch.maximum(pred[:, 2], gt[:, 2]) - torch.minimum(pred[:, 0], gt[:, 0])
    ch = torch.maximum(pred[:, 3], gt[:, 3]) - torch.minimum(pred[:, 1], gt[:, 1])
    c2 = cw ** 2 + ch ** 2 + eps
    dx = pred[:, 0] + pred[:, 2] - gt[:, 0] - gt[:, 2]  # twice the centre offset
    dy = pred[:, 1] + pred[:, 3] - gt[:, 1] - gt[:, 3]
    rho2 = (dx ** 2 + dy ** 2) / 4
    v = (4 / math.pi ** 2) * (torch.atan(gw / (gh + eps)) - torch.atan(pw / (ph + eps))) ** 2
    with torch.no_grad():
        alpha = v / (1 - iou + v + eps)
    return iou - rho2 / c2 - alpha * v


def decode_head(raw: torch.Tensor, head: AnchorHead, net_w: int, net_h: int) -> tuple[torch.Tensor, torch.Tensor,
                                                                                       torch.Tensor]:
    """Raw head output (B, A*(5+nc), gh, gw) -> (boxes (B, A, gh, gw, 4) xyxy in network pixels,
    objectness logits (B, A, gh, gw), class logits (B, A, gh, gw, nc)), the runtime's decode."""
    b, _, gh, gw = raw.shape
    a, nc = head.n_anchors, head.classes
    r = raw.float().view(b, a, 5 + nc, gh, gw).permute(0, 1, 3, 4, 2)
    s = float(head.scale_x_y)
    col = torch.arange(gw, dtype=torch.float32).view(1, 1, 1, gw)
    row = torch.arange(gh, dtype=torch.float32).view(1, 1, gh, 1)
    cx = (col + (torch.sigmoid(r[..., 0]) - 0.5) * s + 0.5) * (net_w / gw)
    cy = (row + (torch.sigmoid(r[..., 1]) - 0.5) * s + 0.5) * (net_h / gh)
    anchors = torch.as_tensor(head.anchors, dtype=torch.float32)
    w = torch.exp(r[..., 2].clamp(max=MAX_LOG_WH)) * anchors[:, 0].view(1, a, 1, 1)
    h = torch.exp(r[..., 3].clamp(max=MAX_LOG_WH)) * anchors[:, 1].view(1, a, 1, 1)
    boxes = torch.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], dim=-1)
    return boxes, r[..., 4], r[..., 5:]


def yolo_loss(outputs: list[torch.Tensor], targets: list[HeadTargets], gt_boxes: list[torch.Tensor],
              heads: tuple[AnchorHead, ...], net_w: int, net_h: int,
              gains: LossGains = LossGains()) -> tuple[torch.Tensor, dict[str, float]]:
    """The loss of one batch (formulation in the module docstring).

    Args:
        outputs: the raw head tensors (``DarknetYolo.forward``), in ``heads`` order.
        targets: ``assign(...)``'s positives, one per head.
        gt_boxes: per image its GT boxes (k, 4) ``x1, y1, x2, y2`` in network pixels (for the ignore rule).
        heads: the heads.
        net_w: network input width.
        net_h: network input height.
        gains: the weights.

    Returns:
        (total loss, its parts as floats: ``box``, ``obj``, ``cls``, per image).
    """
    batch = outputs[0].shape[0]
    box_sum = outputs[0].new_zeros((), dtype=torch.float32)
    obj_sum = box_sum.clone()
    cls_sum = box_sum.clone()
    for raw, tgt, head in zip(outputs, targets, heads, strict=True):
        boxes, obj_logit, cls_logit = decode_head(raw, head, net_w, net_h)
        obj_target = torch.zeros_like(obj_logit)
        weight = torch.ones_like(obj_logit)
        with torch.no_grad():  # the ignore rule: negatives that already overlap a GT well
            for b in range(batch):
                if len(gt_boxes[b]):
                    best = box_iou(boxes[b].reshape(-1, 4), gt_boxes[b]).max(dim=1).values
                    weight[b] = (best <= gains.ignore_thresh).float().view_as(weight[b])
        if len(tgt):
            idx = (torch.from_numpy(tgt.image), torch.from_numpy(tgt.anchor), torch.from_numpy(tgt.gy),
                   torch.from_numpy(tgt.gx))
            obj_target[idx] = 1.0
            weight[idx] = 1.0
            box_sum = box_sum + (1.0 - ciou(boxes[idx], torch.from_numpy(tgt.box))).sum()
            onehot = F.one_hot(torch.from_numpy(tgt.cls), head.classes).float()
            cls_sum = cls_sum + F.binary_cross_entropy_with_logits(cls_logit[idx], onehot, reduction="sum")
        obj_sum = obj_sum + (F.binary_cross_entropy_with_logits(obj_logit, obj_target, reduction="none")
                             * weight).sum()
    total = (gains.box * box_sum + gains.obj * obj_sum + gains.cls * cls_sum) / batch
    parts = {"box": float(box_sum.detach()) / batch, "obj": float(obj_sum.detach()) / batch,
             "cls": float(cls_sum.detach()) / batch}
    return total, parts
