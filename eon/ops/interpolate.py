"""Inverse-distance interpolation over the 3 nearest known points (PointNet++ feature propagation)."""

from __future__ import annotations

import torch
from torch import Tensor

from ._checks import check_cloud
from .indexing import gather
from .neighbors import knn


def three_interpolate(query: Tensor, known: Tensor, known_features: Tensor, backend: str = "auto") -> Tensor:
    """Interpolate features of ``known`` points at ``query`` points.

    query [B,Q,3], known [B,M,3], known_features [B,M,*F] -> [B,Q,*F] (e.g. F = (C, G) for
    equivariant features). Weights over the 3 nearest known points (all of them when M < 3) are
    ``1 / (d + 1e-8)`` normalised to sum to 1, with d the Euclidean (not squared) distance, as in
    PointNet++. The weights are constants for autograd (as in PointNet++: this also avoids the
    infinite gradient of sqrt at d = 0); the output is differentiable w.r.t. the features.
    """
    check_cloud(known, "known")
    if known_features.dim() < 2 or known_features.shape[:2] != known.shape[:2]:
        raise ValueError(f"three_interpolate: known_features must be [B,M,*F] with [B,M]="
                         f"{list(known.shape[:2])}, got {tuple(known_features.shape)}")
    with torch.no_grad():
        dist2, idx = knn(known, query, min(3, known.shape[1]), backend=backend)
        weight = 1.0 / (dist2.sqrt() + 1e-8)
        weight = weight / weight.sum(-1, keepdim=True)
    weight = weight.to(known_features.dtype).view(*weight.shape, *([1] * (known_features.dim() - 2)))
    out = gather(known_features, idx[..., 0]) * weight[:, :, 0]
    for j in range(1, idx.shape[-1]):  # one neighbour at a time: no [B,Q,3,*F] intermediate
        out = torch.addcmul(out, gather(known_features, idx[..., j]), weight[:, :, j])
    return out
