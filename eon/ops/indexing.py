"""Batched index gather (grouping)."""

from __future__ import annotations

import torch
from torch import Tensor

from .tracing import tracing


def gather(x: Tensor, idx: Tensor) -> Tensor:
    """Batched gather along the point axis: x [B,P,*F], idx long [B,*I] -> [B,*I,*F].

    ``out[b, i...] = x[b, idx[b, i...]]``; for grouping, ``gather(features, ball_idx)`` gives
    [B,S,k,*F]. Differentiable w.r.t. ``x``.
    """
    if x.dim() < 2:
        raise ValueError(f"gather: x must have shape [B,P,*F], got {tuple(x.shape)}")
    if idx.dtype != torch.long or idx.dim() < 1 or idx.shape[0] != x.shape[0]:
        raise ValueError(f"gather: idx must be a long tensor [B,*I] with B={x.shape[0]}, "
                         f"got {idx.dtype} {tuple(idx.shape)}")
    if idx.numel() and not tracing() and (int(idx.min()) < 0 or int(idx.max()) >= x.shape[1]):
        raise ValueError(f"gather: indices must lie in [0, {x.shape[1]}), got range "
                         f"[{int(idx.min())}, {int(idx.max())}]")
    batch, num = x.shape[:2]
    # one index_select on the flattened batch: much faster on CPU than advanced indexing
    offset = (torch.arange(batch, device=x.device) * num).view(-1, *([1] * (idx.dim() - 1)))
    flat = x.reshape(batch * num, *x.shape[2:]).index_select(0, (idx + offset).reshape(-1))
    return flat.view(*idx.shape, *x.shape[2:])


def gather_by_branch(x: Tensor, idx: Tensor) -> Tensor:
    """Grouping of an equivariant feature, branch-major: x [B,P,C,G], idx long [B,S,n] -> [B,S,G,n,C].

    ``out[b, s, g, j] = x[b, idx[b, s, j], :, g]``: each branch's neighbourhoods contiguous, the
    layout a per-branch contraction over neighbours reads, built by one gather of channel rows
    (transposing the small source, not the grouped result). Differentiable w.r.t. ``x``.
    """
    if x.dim() != 4:
        raise ValueError(f"gather_by_branch: x must have shape [B,P,C,G], got {tuple(x.shape)}")
    batch, num, channels, branches = x.shape
    rows = x.transpose(-1, -2).reshape(batch, num * branches, channels)  # row p*G + g = x[b, p, :, g]
    branch = torch.arange(branches, device=idx.device).view(branches, 1)
    if idx.numel() and not tracing() and (int(idx.min()) < 0 or int(idx.max()) >= num):
        raise ValueError(f"gather_by_branch: indices must lie in [0, {num}), got range "
                         f"[{int(idx.min())}, {int(idx.max())}]")
    return gather(rows, idx.unsqueeze(-2) * branches + branch)
