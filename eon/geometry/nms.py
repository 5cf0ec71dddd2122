"""Greedy non-maximum suppression of oriented 3D boxes ``(cx, cy, cz, dx, dy, dz, yaw)``."""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from eon.geometry.iou import box_iou_3d, box_iou_bev


def nms_3d(boxes: Tensor, scores: Tensor, iou_threshold: float, bev: bool = False,
           max_kept: int | None = None) -> Tensor:
    """Indices (long [K], by descending score) of the boxes [N,7] that greedy NMS keeps.

    A box is dropped when its IoU (3D, or bird's eye with ``bev``) with a kept, higher-scoring box
    is strictly greater than ``iou_threshold``. Equal scores keep the lower index first. With
    ``max_kept`` the pass stops once that many are kept (the first ``max_kept`` of the full result).
    """
    return _greedy_nms(boxes, scores, None, iou_threshold, bev, max_kept)


def batched_nms_3d(boxes: Tensor, scores: Tensor, labels: Tensor, iou_threshold: float, bev: bool = False,
                   max_kept: int | None = None) -> Tensor:
    """Class-aware ``nms_3d``: boxes [N,7] with different ``labels`` [N] never suppress each other."""
    return _greedy_nms(boxes, scores, labels, iou_threshold, bev, max_kept)


def _greedy_nms(boxes: Tensor, scores: Tensor, labels: Tensor | None, iou_threshold: float, bev: bool,
                max_kept: int | None) -> Tensor:
    """Greedy pass in score order. IoUs are computed only between each kept box and the boxes
    still alive after it (not the full [N,N] matrix): thousands of clustered candidates (PointRCNN's
    9000 proposals on a few cars) cost a row per kept box, not a row per candidate."""
    _check_inputs(boxes, scores, labels, iou_threshold)
    if max_kept is not None and max_kept < 1:
        raise ValueError(f"NMS max_kept must be >= 1, got {max_kept}")
    order = torch.argsort(scores, descending=True, stable=True)
    sorted_boxes = boxes[order]
    iou_fn = box_iou_bev if bev else box_iou_3d
    alive = np.ones(len(order), dtype=bool)
    sorted_labels = None if labels is None else labels[order].cpu().numpy()
    kept = []
    for i in range(len(order)):
        if not alive[i]:
            continue
        kept.append(i)
        if max_kept is not None and len(kept) == max_kept:
            break
        rest = i + 1 + np.flatnonzero(alive[i + 1:])
        if sorted_labels is not None:
            rest = rest[sorted_labels[rest] == sorted_labels[i]]
        if len(rest) == 0:
            continue
        candidates = torch.as_tensor(rest, device=boxes.device)
        iou = iou_fn(sorted_boxes[i : i + 1], sorted_boxes[candidates])[0]
        alive[rest[(iou > iou_threshold).cpu().numpy()]] = False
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
