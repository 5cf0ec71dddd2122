"""Farthest point sampling (FPS), batched, deterministic and rotation invariant."""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from ._checks import check_cloud, use_fast_path
from .tracing import scan_steps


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
    x, y, z = (xyz[..., i].contiguous() for i in range(3))  # [B,P] planes: faster than strided
    first = torch.zeros(batch, 1, dtype=torch.long, device=xyz.device)
    if n == 1:
        return first

    def pick(carry, _):
        min_d2, last = carry
        dx, dy, dz = x - x.gather(1, last), y - y.gather(1, last), z - z.gather(1, last)
        min_d2 = torch.minimum(min_d2, dx * dx + dy * dy + dz * dz)  # the sq_dist formula
        last = min_d2.argmax(dim=1, keepdim=True)  # first maximum: ties to the lowest index
        return (min_d2, last), last[:, 0].clone()

    min_d2 = torch.full((batch, num), float("inf"), dtype=xyz.dtype, device=xyz.device)
    _, picks = scan_steps(pick, (min_d2, first), torch.empty(n - 1, 0, device=xyz.device))  # [n-1,B]
    return torch.cat([first, picks.transpose(0, 1)], dim=1)
