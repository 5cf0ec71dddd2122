"""Shared (pointwise) MLP helpers: Linear + BatchNorm + activation on the last axis."""

from __future__ import annotations

from collections.abc import Sequence

from torch import Tensor, nn


def batch_norm_channels(norm: nn.BatchNorm1d, x: Tensor, channel_dim: int = -1) -> Tensor:
    """Apply ``norm`` over the channel axis ``channel_dim`` of x, statistics over every other axis."""
    moved = x.movedim(channel_dim, -1)
    flat = norm(moved.reshape(-1, moved.shape[-1]))
    return flat.reshape(moved.shape).movedim(-1, channel_dim)


class SharedMLP(nn.Module):
    """A stack of (Linear without bias -> BatchNorm -> activation) applied to the last axis.

    Equivalent to PointNet's 1x1 convolutions: the same weights for every point, neighbour and
    group element. BatchNorm statistics are shared over all leading axes.

    channels: (in, hidden..., out). forward: [..., in] -> [..., out].
    """

    def __init__(self, channels: Sequence[int], activation: nn.Module | None = None):
        super().__init__()
        channels = [int(c) for c in channels]
        if len(channels) < 2 or min(channels) < 1:
            raise ValueError(f"SharedMLP needs at least (in, out) positive channel counts, got {channels}")
        self.channels = channels
        self.linears = nn.ModuleList(nn.Linear(a, b, bias=False) for a, b in zip(channels[:-1], channels[1:]))
        self.norms = nn.ModuleList(nn.BatchNorm1d(b) for b in channels[1:])
        self.activation = nn.ReLU() if activation is None else activation

    def forward(self, x: Tensor) -> Tensor:
        if x.shape[-1] != self.channels[0]:
            raise ValueError(f"SharedMLP expects {self.channels[0]} input channels, got {x.shape[-1]}")
        for linear, norm in zip(self.linears, self.norms):
            x = self.activation(batch_norm_channels(norm, linear(x)))
        return x
