"""Greedy non-maximum suppression of oriented 3D boxes ``(cx, cy, cz, dx, dy, dz, yaw)``."""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from eon.geometry.iou import box_iou_3d, box_iou_bev
from eon.ops import scan_steps, tracing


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


def nms_keep_mask(boxes: Tensor, scores: Tensor, labels: Tensor | None, iou_threshold: float,
                  bev: bool = False) -> Tensor:
    """bool [N]: True for the boxes [N,7] that `batched_nms_3d` keeps (``labels`` None: `nms_3d`).

    Eagerly the greedy pass below; while `tracing` the same rule in fixed shapes (the [N,N] IoU
    matrix, then one scan step per box in score order), which torch.export can hold.
    """
    if not tracing():
        keep = torch.zeros(len(boxes), dtype=torch.bool, device=boxes.device)
        keep[_greedy_nms(boxes, scores, labels, iou_threshold, bev, None)] = True
        return keep
    order = torch.argsort(scores, descending=True, stable=True)
    ranked = boxes[order]
    suppress = (box_iou_bev if bev else box_iou_3d)(ranked, ranked) > iou_threshold  # [N,N]
    if labels is not None:
        suppress &= labels[order][:, None] == labels[order][None, :]
    suppress &= torch.ones_like(suppress).triu(diagonal=1)  # a box suppresses lower-scored ones only

    def visit(alive, row):  # row i in score order: kept when still alive, then suppresses its overlaps
        overlaps, me = row
        kept = (alive & me).any()
        return alive & ~(overlaps & kept), kept

    eye = torch.eye(len(boxes), dtype=torch.bool, device=boxes.device)
    _, kept = scan_steps(visit, torch.ones(len(boxes), dtype=torch.bool, device=boxes.device), (suppress, eye))
    return torch.zeros_like(kept).scatter(0, order, kept)


_BLOCK = 256  # rows of the IoU matrix computed at a time


def _greedy_nms(boxes: Tensor, scores: Tensor, labels: Tensor | None, iou_threshold: float, bev: bool,
                max_kept: int | None) -> Tensor:
    _check_inputs(boxes, scores, labels, iou_threshold)
    if max_kept is not None and max_kept < 1:
        raise ValueError(f"NMS max_kept must be >= 1, got {max_kept}")
    order = torch.argsort(scores, descending=True, stable=True)
    if labels is None:
        kept = _greedy_sorted(boxes[order], iou_threshold, bev, max_kept)
    else:  # classes never suppress each other: one pass per class, merged back in score order
        sorted_labels = labels[order]
        kept = torch.cat([group[_greedy_sorted(boxes[order[group]], iou_threshold, bev, max_kept)]
                          for group in (torch.nonzero(sorted_labels == c).flatten() for c in sorted_labels.unique())]
                         ) if len(order) else order
        kept = kept.sort().values[:max_kept]
    return order[kept]


def _greedy_sorted(boxes: Tensor, iou_threshold: float, bev: bool, max_kept: int | None) -> Tensor:
    """Greedy pass over boxes [N,7] already in score order -> kept positions (long [K], ascending).

    Lazily, a block of candidates at a time: a block is first tested against the boxes kept so
    far, then its survivors against each other; later boxes are never looked at before their
    block. So the IoUs computed are about (kept) x (boxes scanned), and with ``max_kept`` the
    scan stops at the box that fills it: PointRCNN's 1024 candidates of which 128 are kept at a
    BEV IoU of 0.8 cost the first ~150 boxes, not rows x all 1024. The rule (and so the result)
    is the full greedy pass's."""
    iou_fn = box_iou_bev if bev else box_iou_3d
    kept: list[int] = []
    start = 0
    while start < len(boxes):
        # with max_kept, about as many boxes as should fill it at the survival rate so far (the
        # first block of 128 to keep is 128 boxes, not 256; under heavy suppression blocks grow
        # instead of shrinking to a few boxes a call). The result does not depend on the block size.
        block = _BLOCK
        if max_kept is not None:
            survival = len(kept) / start if start else 1.0
            block = min(_BLOCK, max(16, math.ceil((max_kept - len(kept)) / max(survival, 1.0 / _BLOCK))))
        rows = np.arange(start, min(start + block, len(boxes)))
        start += block
        if kept:  # suppressed by a box kept in an earlier block
            earlier = boxes[torch.as_tensor(kept, device=boxes.device)]
            hit = (iou_fn(earlier, boxes[torch.as_tensor(rows, device=boxes.device)]) > iou_threshold).cpu().numpy()
            rows = rows[~hit.any(axis=0)]
        if len(rows) == 0:
            continue
        candidates = boxes[torch.as_tensor(rows, device=boxes.device)]
        # the greedy pass is inherently sequential; numpy keeps it cheap on any device
        overlaps = (iou_fn(candidates, candidates) > iou_threshold).cpu().numpy()
        alive = np.ones(len(rows), dtype=bool)
        for i, row in enumerate(rows):
            if not alive[i]:
                continue
            kept.append(int(row))
            if max_kept is not None and len(kept) == max_kept:
                break
            alive[i + 1:] &= ~overlaps[i, i + 1:]
        if max_kept is not None and len(kept) == max_kept:
            break
    return torch.as_tensor(kept, dtype=torch.long, device=boxes.device)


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
