"""Ball query and k nearest neighbours, batched, with PointNet++ semantics.

Distances are float squared distances from ``_checks.sq_dist``. The torch path works on CPU and
CUDA and bounds memory by processing centres/queries in chunks (about 4M distances at a time).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from ._checks import check_cloud, check_pair, chunk_size, sq_dist, use_fast_path
from .indexing import gather


def ball_query(xyz: Tensor, centers: Tensor, radius: float, k: int, backend: str = "auto") -> tuple[Tensor, Tensor]:
    """The first ``k`` points (in index order) within ``radius`` of each centre.

    xyz [B,P,3], centers [B,S,3] -> (idx long [B,S,k], count long [B,S]). A point is inside when
    its squared distance is ``< radius*radius`` (computed in the input dtype). Unused slots repeat
    the first hit; an empty ball gives index 0 everywhere and count 0. ``count = min(hits, k)``.
    """
    check_cloud(xyz, "xyz")
    check_cloud(centers, "centers", allow_empty=True)
    check_pair(xyz, centers, "centers")
    radius = float(radius)
    if not np.isfinite(radius) or radius <= 0:
        raise ValueError(f"ball_query: radius must be a finite positive number, got {radius}")
    if not isinstance(k, int) or k < 1:
        raise ValueError(f"ball_query: k must be a positive integer, got {k!r}")
    xyz, centers = xyz.detach(), centers.detach()
    r = torch.tensor(radius, dtype=xyz.dtype)
    r2 = float(r * r)  # exactly representable in the input dtype
    if use_fast_path(backend, xyz):
        from .cpu_fast import ball_query_np

        res = [ball_query_np(p, c, np.float32(r2), radius, k) for p, c in zip(xyz.numpy(), centers.numpy())]
        return torch.from_numpy(np.stack([a for a, _ in res])), torch.from_numpy(np.stack([b for _, b in res]))
    return _ball_query_torch(xyz, centers, r2, k)


def _ball_query_torch(xyz: Tensor, centers: Tensor, r2: float, k: int) -> tuple[Tensor, Tensor]:
    batch, num, _ = xyz.shape
    arange = torch.arange(num, device=xyz.device)
    step = chunk_size(batch * num)
    idx, count = [], []
    for s0 in range(0, centers.shape[1], step):
        d2 = sq_dist(xyz.unsqueeze(1), centers[:, s0:s0 + step].unsqueeze(2))  # [B,C,P]
        hit = d2 < r2
        key = torch.where(hit, arange, num)  # misses sort after every hit
        first = key.topk(min(k, num), dim=-1, largest=False, sorted=True).values
        if k > num:
            first = torch.cat([first, first.new_full((*first.shape[:-1], k - num), num)], dim=-1)
        head = first[..., :1]
        head = torch.where(head == num, 0, head)
        idx.append(torch.where(first == num, head, first))
        count.append(hit.sum(-1).clamp(max=k))
    if not idx:
        empty = torch.zeros(batch, 0, dtype=torch.long, device=xyz.device)
        return empty.unsqueeze(-1).expand(batch, 0, k).contiguous(), empty
    return torch.cat(idx, dim=1), torch.cat(count, dim=1)


def knn(xyz: Tensor, query: Tensor, k: int, backend: str = "auto") -> tuple[Tensor, Tensor]:
    """The ``k`` nearest points of ``xyz`` to each query point.

    xyz [B,P,3], query [B,Q,3] -> (dist2 [B,Q,k], idx long [B,Q,k]), ascending squared distance,
    ties to the lower index. dist2 is recomputed from the coordinates with the shared formula, so
    it is differentiable w.r.t. xyz and query (the selection itself is not).
    """
    check_cloud(xyz, "xyz")
    check_cloud(query, "query", allow_empty=True)
    check_pair(xyz, query, "query")
    num = xyz.shape[1]
    if not isinstance(k, int) or k < 1 or k > num:
        raise ValueError(f"knn: need 1 <= k <= P={num}, got k={k!r}")
    pts, qry = xyz.detach(), query.detach()
    if use_fast_path(backend, pts):
        from .cpu_fast import knn_np

        rows = []
        for b, (p, q) in enumerate(zip(pts.numpy(), qry.numpy())):
            idx_b, exact = knn_np(p, q, k)
            idx_b = torch.from_numpy(idx_b)
            if not exact.all():  # ties at the k-th distance: settle those rows by brute force
                redo = torch.from_numpy(np.flatnonzero(~exact))
                idx_b[redo] = _knn_torch(pts[b:b + 1], qry[b:b + 1, redo], k)[0]
            rows.append(idx_b)
        idx = torch.stack(rows)
    else:
        idx = _knn_torch(pts, qry, k)
    return sq_dist(query.unsqueeze(2), gather(xyz, idx)), idx


def _knn_torch(xyz: Tensor, query: Tensor, k: int) -> Tensor:
    batch, num, _ = xyz.shape
    step = chunk_size(batch * num)
    out = [_smallest_k(sq_dist(xyz.unsqueeze(1), query[:, q0:q0 + step].unsqueeze(2)), k)
           for q0 in range(0, query.shape[1], step)]
    if not out:
        return torch.zeros(batch, 0, k, dtype=torch.long, device=xyz.device)
    return torch.cat(out, dim=1)


def _smallest_k(d2: Tensor, k: int) -> Tensor:
    """Indices of the k smallest along the last axis, ascending, ties to the lower index."""
    if d2.dtype == torch.float32:
        # d2 >= 0, so its int32 bits order like the values; packing the index in the low word
        # makes every key unique and topk's tie order irrelevant
        arange = torch.arange(d2.shape[-1], device=d2.device)
        key = (d2.view(torch.int32).long() << 32) | arange
        return key.topk(k, dim=-1, largest=False, sorted=True).values & 0xFFFFFFFF
    return torch.sort(d2, dim=-1, stable=True).indices[..., :k]

