"""Greedy non-maximum suppression of oriented 3D boxes ``(cx, cy, cz, dx, dy, dz, yaw)``."""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from eon.geometry.iou import box_iou_3d, box_iou_bev


def nms_3d(boxes: Tensor, scores: Tensor, iou_threshold: float, bev: bool = False) -> Tensor:
    """Indices (long [K], by descending score) of the boxes [N,7] that greedy NMS keeps.

    A box is dropped when its IoU (3D, or bird's eye with ``bev``) with a kept, higher-scoring box
    is strictly greater than ``iou_threshold``. Equal scores keep the lower index first.
    """
    return _greedy_nms(boxes, scores, None, iou_threshold, bev)


def batched_nms_3d(boxes: Tensor, scores: Tensor, labels: Tensor, iou_threshold: float, bev: bool = False) -> Tensor:
    """Class-aware ``nms_3d``: boxes [N,7] with different ``labels`` [N] never suppress each other."""
    return _greedy_nms(boxes, scores, labels, iou_threshold, bev)


def _greedy_nms(boxes: Tensor, scores: Tensor, labels: Tensor | None, iou_threshold: float, bev: bool) -> Tensor:
    _check_inputs(boxes, scores, labels, iou_threshold)
    order = torch.argsort(scores, descending=True, stable=True)
    sorted_boxes = boxes[order]
    iou = box_iou_bev(sorted_boxes, sorted_boxes) if bev else box_iou_3d(sorted_boxes, sorted_boxes)
    overlaps = iou > iou_threshold
    if labels is not None:
        sorted_labels = labels[order]
        overlaps &= sorted_labels[:, None] == sorted_labels[None, :]
    # the greedy pass is inherently sequential; numpy keeps it cheap on any device
    overlaps_np = overlaps.cpu().numpy()
    suppressed = np.zeros(len(overlaps_np), dtype=bool)
    kept = []
    for i in range(len(overlaps_np)):
        if not suppressed[i]:
            kept.append(i)
            suppressed |= overlaps_np[i]
    kept_sorted = torch.as_tensor(kept, dtype=torch.long, device=boxes.device)
    return order[kept_sorted]


def _check_inputs(boxes: Tensor, scores: Tensor, labels: Tensor | None, iou_threshold: float) -> None:
    if boxes.dim() != 2 or boxes.shape[-1] != 7:
        raise ValueError(f"NMS boxes must have shape [N, 7], got {list(boxes.shape)}")
    if scores.shape != boxes.shape[:1]:
        raise ValueError(f"NMS scores must have shape [{boxes.shape[0]}], got {list(scores.shape)}")
    if not torch.isfinite(scores).all():
        raise ValueError("NMS scores contain NaN or infinite values")
    if labels is not None and labels.shape != boxes.shape[:1]:
        raise ValueError(f"NMS labels must have shape [{boxes.shape[0]}], got {list(labels.shape)}")
    if not 0.0 <= float(iou_threshold) <= 1.0:
        raise ValueError(f"NMS iou_threshold must be in [0, 1], got {iou_threshold}")
