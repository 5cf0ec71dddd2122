"""Rigid kernel point convolution (KPConv, Thomas et al. 2019) and its C_N-equivariant lift.

A KPConv output at a centre point is ``sum_n sum_k h(x_n - p_k) W_k f_n`` over the neighbours n
(relative positions x_n = neighbour - centre) and kernel points p_k, with the linear influence
``h(y) = max(1 - |y| / extent, 0)`` and ``extent = radius / 2.5``. Aggregation is a plain sum over
neighbours (no normalisation; a BatchNorm follows in the backbones) and there is no bias.

Kernel point disposition (fixed, deterministic, no random state): one point at the centre and
``num_kernel_points - 1`` points on the sphere of radius ``0.66 * radius``, placed by the golden
angle spiral (point i at height ``z_i = 1 - (2i + 1) / M`` and azimuth ``i * pi * (3 - sqrt(5))``).
The spiral spreads the points nearly uniformly without an optimisation step.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from eon.geometry.group import rotate_points_by_element

KERNEL_SHELL_FRACTION = 0.66
EXTENT_DIVISOR = 2.5


def kernel_point_disposition(radius: float, num_kernel_points: int = 15) -> Tensor:
    """[K,3] kernel points: the centre, then K-1 golden-spiral points at ``0.66 * radius``."""
    if num_kernel_points < 1:
        raise ValueError(f"num_kernel_points must be >= 1, got {num_kernel_points}")
    if not radius > 0:
        raise ValueError(f"KPConv radius must be positive, got {radius}")
    shell = num_kernel_points - 1
    points = [[0.0, 0.0, 0.0]]
    golden_angle = math.pi * (3.0 - math.sqrt(5.0))
    for i in range(shell):
        z = 1.0 - (2.0 * i + 1.0) / shell
        r = math.sqrt(max(0.0, 1.0 - z * z))
        points.append([r * math.cos(i * golden_angle), r * math.sin(i * golden_angle), z])
    return torch.tensor(points, dtype=torch.float32) * (KERNEL_SHELL_FRACTION * radius)


def kernel_influence(rel_xyz: Tensor, kernel_points: Tensor, extent: float) -> Tensor:
    """Linear influence [..., n, K] of kernel points [K,3] on relative positions [..., n, 3]."""
    # squared distance from coordinate differences, so exact rotations give identical values
    d2 = (rel_xyz[..., 0:1] - kernel_points[:, 0]) ** 2
    d2 = d2 + (rel_xyz[..., 1:2] - kernel_points[:, 1]) ** 2
    d2 = d2 + (rel_xyz[..., 2:3] - kernel_points[:, 2]) ** 2
    # the clamp keeps the gradient finite when a neighbour sits exactly on a kernel point
    return torch.clamp(1.0 - torch.sqrt(d2.clamp_min(1e-20)) / extent, min=0.0)


class KPConv(nn.Module):
    """Rigid KPConv on grouped neighbourhoods.

    forward(rel_xyz [...,n,3] neighbour - centre, neighbor_features [...,n,Cin],
            valid_mask [...,n] bool, optional: False entries contribute nothing) -> [..., Cout]
    (the leading axes are typically [B,S]).
    """

    def __init__(self, in_channels: int, out_channels: int, radius: float, num_kernel_points: int = 15):
        super().__init__()
        if in_channels < 1 or out_channels < 1:
            raise ValueError(f"KPConv needs positive channel counts, got {in_channels} -> {out_channels}")
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.radius = float(radius)
        self.extent = self.radius / EXTENT_DIVISOR
        self.register_buffer("kernel_points", kernel_point_disposition(radius, num_kernel_points))
        self.weight = nn.Parameter(torch.empty(num_kernel_points, in_channels, out_channels))
        # fan-in = K * Cin, as for a linear layer on the kernel-weighted features
        bound = 1.0 / math.sqrt(num_kernel_points * in_channels)
        nn.init.uniform_(self.weight, -math.sqrt(3.0) * bound, math.sqrt(3.0) * bound)

    @property
    def num_kernel_points(self) -> int:
        return self.kernel_points.shape[0]

    def _check(self, rel_xyz: Tensor, neighbor_features: Tensor) -> None:
        if rel_xyz.shape[-1] != 3:
            raise ValueError(f"KPConv rel_xyz must end in 3 coordinates, got {list(rel_xyz.shape)}")
        if neighbor_features.shape[-1] != self.in_channels:
            raise ValueError(
                f"KPConv expects {self.in_channels} input feature channels, got {neighbor_features.shape[-1]}"
            )

    def _convolve(self, rel_xyz: Tensor, features: Tensor, valid_mask: Tensor | None, kernel_points: Tensor) -> Tensor:
        influence = kernel_influence(rel_xyz, kernel_points, self.extent)  # [..., n, K]
        if valid_mask is not None:
            influence = influence * valid_mask.unsqueeze(-1).to(influence.dtype)
        weighted = influence.transpose(-1, -2) @ features  # [..., K, Cin]
        return weighted.flatten(-2) @ self.weight.reshape(-1, self.out_channels)

    def forward(self, rel_xyz: Tensor, neighbor_features: Tensor, valid_mask: Tensor | None = None) -> Tensor:
        self._check(rel_xyz, neighbor_features)
        if rel_xyz.shape[:-1] != neighbor_features.shape[:-1]:
            raise ValueError(
                f"KPConv rel_xyz {list(rel_xyz.shape)} and features {list(neighbor_features.shape)} disagree"
            )
        return self._convolve(rel_xyz, neighbor_features, valid_mask, self.kernel_points)


class EquivariantKPConv(KPConv):
    """C_N-equivariant KPConv: branch g is the plain KPConv on the neighbourhood rotated by g^-1.

    The same weights serve every branch (no copy). Rotating the input by g^-1 is the same as
    rotating the kernel points by g (paper eq. 1).

    forward(rel_xyz [B,S,n,3], neighbor_features [B,S,n,Cin,G] (or plain [B,S,n,Cin]: the
    first-layer lift, the same features for every branch), valid_mask [B,S,n] optional)
    -> [B,S,Cout,G].
    """

    def __init__(
        self, in_channels: int, out_channels: int, radius: float, num_rotations: int, num_kernel_points: int = 15
    ):
        super().__init__(in_channels, out_channels, radius, num_kernel_points)
        if num_rotations < 1:
            raise ValueError(f"num_rotations must be >= 1, got {num_rotations}")
        self.num_rotations = num_rotations

    def forward(self, rel_xyz: Tensor, neighbor_features: Tensor, valid_mask: Tensor | None = None) -> Tensor:
        g_count = self.num_rotations
        if neighbor_features.dim() == rel_xyz.dim() + 1:
            if neighbor_features.shape[-1] != g_count:
                raise ValueError(
                    f"EquivariantKPConv expects a group axis of size {g_count}, got {list(neighbor_features.shape)}"
                )
            features = neighbor_features.movedim(-1, -3)  # [B,S,G,n,Cin]
        else:
            features = neighbor_features.unsqueeze(-3)  # lift: [B,S,1,n,Cin], broadcast over branches
        self._check(rel_xyz, features)
        if rel_xyz.shape[:-2] != features.shape[:-3] or rel_xyz.shape[-2] != features.shape[-2]:
            raise ValueError(
                f"EquivariantKPConv rel_xyz {list(rel_xyz.shape)} and features {list(neighbor_features.shape)} disagree"
            )
        rotated = torch.stack([rotate_points_by_element(rel_xyz, -g, g_count) for g in range(g_count)], dim=-3)
        mask = None if valid_mask is None else valid_mask.unsqueeze(-2)  # [B,S,1,n]
        out = self._convolve(rotated, features, mask, self.kernel_points)  # [B,S,G,Cout]
        return out.movedim(-2, -1)
