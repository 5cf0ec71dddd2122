"""Greedy non-maximum suppression of oriented 3D boxes ``(cx, cy, cz, dx, dy, dz, yaw)``."""

from __future__ import annotations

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

    The IoU matrix is computed a block of rows at a time, against the boxes still alive after the
    block's start only, and the pass stops at ``max_kept``: PointRCNN's 9000 clustered candidates
    of which 100 are kept cost a few blocks, not the [N,N] matrix."""
    iou_fn = box_iou_bev if bev else box_iou_3d
    alive = np.ones(len(boxes), dtype=bool)
    kept: list[int] = []
    start = 0
    while start < len(boxes):
        # a block no taller than the boxes still to keep: with max_kept=64 of 256 candidates the
        # first block is 64 rows, not 256 (the result does not depend on the block size)
        block = _BLOCK if max_kept is None else min(_BLOCK, max(8, max_kept - len(kept)))
        rows = start + np.flatnonzero(alive[start : start + block])
        start += block
        if len(rows) == 0:
            continue
        cols = rows[0] + np.flatnonzero(alive[rows[0]:])
        # the greedy pass is inherently sequential; numpy keeps it cheap on any device
        overlaps = (iou_fn(boxes[torch.as_tensor(rows, device=boxes.device)],
                           boxes[torch.as_tensor(cols, device=boxes.device)]) > iou_threshold).cpu().numpy()
        for row, overlap in zip(rows, overlaps):
            if not alive[row]:
                continue
            kept.append(int(row))
            if max_kept is not None and len(kept) == max_kept:
                return torch.as_tensor(kept, dtype=torch.long, device=boxes.device)
            hit = cols[overlap]
            alive[hit[hit > row]] = False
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
