"""Farthest point sampling (FPS), batched, deterministic and rotation invariant."""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from ._checks import check_cloud, sq_dist, use_fast_path


def farthest_point_sample(xyz: Tensor, n: int, backend: str = "auto") -> Tensor:
    """Pick ``n`` points of each cloud by farthest point sampling.

    xyz [B,P,3] -> LongTensor [B,n]. Starts at index 0; each next pick maximises the squared
    distance to the picks so far, ties to the lowest index. Once every point is at distance 0
    (n exceeds the number of distinct points) the picks repeat index 0, like the PointNet++ op.
    ``backend``: "torch" (CPU/CUDA), "fast" (numpy, float32 CPU) or "auto" (fast where it
    applies); both give identical indices.
    """
    check_cloud(xyz, "xyz")
    num = xyz.shape[1]
    if not isinstance(n, int) or n < 1 or n > num:
        raise ValueError(f"farthest_point_sample: need 1 <= n <= P={num}, got n={n!r}")
    xyz = xyz.detach()
    if use_fast_path(backend, xyz):
        from .cpu_fast import farthest_point_sample_np

        pts = xyz.contiguous().numpy()
        return torch.from_numpy(np.stack([farthest_point_sample_np(p, n) for p in pts]))
    return _fps_torch(xyz, n)


def _fps_torch(xyz: Tensor, n: int) -> Tensor:
    batch, num, _ = xyz.shape
    rows = torch.arange(batch, device=xyz.device)
    out = torch.zeros(batch, n, dtype=torch.long, device=xyz.device)
    min_d2 = torch.full((batch, num), float("inf"), dtype=xyz.dtype, device=xyz.device)
    last = out[:, 0]
    for i in range(1, n):
        min_d2 = torch.minimum(min_d2, sq_dist(xyz, xyz[rows, last].unsqueeze(1)))
        last = min_d2.argmax(dim=1)  # first maximum: ties to the lowest index
        out[:, i] = last
    return out
