"""PointNet++ set abstraction and feature propagation (Qi et al. 2017), plain and C_N-equivariant.

Plain features are [B,S,C]; equivariant features are [B,S,C,G] with the group axis last. The
equivariant layers compute, for branch g, the plain layer on the input rotated by g^-1 (paper
eq. 1): only the relative xyz channels change with g (rotated per branch), every branch shares the
weights, and a `GroupMixBlock` follows. Sampling and grouping use distances only, so they are
computed once and are the same for every branch and for a rotated scene.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from eon.geometry.group import rotate_points_by_element
from eon.nn.group_conv import GroupMixBlock
from eon.nn.mlp import SharedMLP
from eon.ops import ball_query, farthest_point_sample, gather, three_interpolate


def sample_and_group(xyz: Tensor, npoint: int, radius: float, nsample: int, index: Tensor | None = None):
    """FPS (unless the centres ``index`` long [B,S] are given) then ball query.

    xyz [B,P,3] -> (index long [B,S] (into xyz), new_xyz [B,S,3], neighbor_index long [B,S,k],
    count long [B,S] (neighbours found, at most k), rel_xyz [B,S,k,3] neighbour - centre).
    """
    if xyz.shape[1] < npoint:
        raise ValueError(f"cannot sample {npoint} points from a cloud of {xyz.shape[1]}")
    if index is None:
        index = farthest_point_sample(xyz, npoint)
    new_xyz = gather(xyz, index)
    neighbor_index, count = ball_query(xyz, new_xyz, radius, nsample)
    rel_xyz = gather(xyz, neighbor_index) - new_xyz.unsqueeze(2)
    return index, new_xyz, neighbor_index, count, rel_xyz


def rotate_per_branch(rel_xyz: Tensor, num_rotations: int) -> Tensor:
    """[B,S,k,3] -> [B,S,G,k,3]: branch g holds rel_xyz rotated by g^-1 (exact for 90 degrees)."""
    return torch.stack([rotate_points_by_element(rel_xyz, -g, num_rotations) for g in range(num_rotations)], dim=2)


class SetAbstraction(nn.Module):
    """PointNet++ SA: FPS -> ball query -> [rel_xyz (/ radius), features] -> shared MLP -> max.

    forward(xyz [B,P,3], features [B,P,C] or None) -> (new_xyz [B,S,3], new_features [B,S,C'],
    index long [B,S] into xyz). C = in_channels (0 for xyz only), C' = mlp_channels[-1].
    """

    def __init__(
        self,
        npoint: int,
        radius: float,
        nsample: int,
        in_channels: int,
        mlp_channels: Sequence[int],
        normalize_xyz: bool = True,
        activation: nn.Module | None = None,
    ):
        super().__init__()
        self.npoint, self.radius, self.nsample = npoint, float(radius), nsample
        self.in_channels = in_channels
        self.normalize_xyz = normalize_xyz
        self.mlp = SharedMLP([in_channels + 3, *mlp_channels], activation)
        self.out_channels = self.mlp.channels[-1]

    def _check_features(self, xyz: Tensor, features: Tensor | None) -> None:
        channels = 0 if features is None or features.dim() < 3 else features.shape[2]
        if channels != self.in_channels:
            raise ValueError(f"{type(self).__name__} expects {self.in_channels} feature channels, got {channels}")
        if features is not None and features.shape[:2] != xyz.shape[:2]:
            raise ValueError(f"features {list(features.shape)} do not match points {list(xyz.shape)}")

    def _group(self, xyz: Tensor, index: Tensor | None = None):
        index, new_xyz, neighbor_index, _, rel_xyz = sample_and_group(xyz, self.npoint, self.radius, self.nsample, index)
        if self.normalize_xyz:
            rel_xyz = rel_xyz / self.radius
        return index, new_xyz, neighbor_index, rel_xyz

    def forward(self, xyz: Tensor, features: Tensor | None = None, index: Tensor | None = None):
        """``index`` long [B,S] (optional): use these centres instead of running FPS."""
        self._check_features(xyz, features)
        index, new_xyz, neighbor_index, grouped = self._group(xyz, index)
        if features is not None:
            grouped = torch.cat([grouped, gather(features, neighbor_index)], dim=-1)
        # padded neighbours repeat the first hit, so they do not change the max
        return new_xyz, self.mlp(grouped).amax(dim=-2), index


class EquivariantSetAbstraction(SetAbstraction):
    """C_N-equivariant SA: branch g sees rel_xyz rotated by g^-1 and features branch g.

    forward(xyz [B,P,3], features [B,P,C,G], plain [B,P,C] (lift: every branch sees the same
    features) or None) -> (new_xyz [B,S,3], new_features [B,S,C',G], index long [B,S]).
    """

    def __init__(self, *args, num_rotations: int, **kwargs):
        """The arguments of `SetAbstraction`, plus the group size ``num_rotations`` (keyword)."""
        super().__init__(*args, **kwargs)
        self.num_rotations = num_rotations
        self.mix = GroupMixBlock(self.out_channels, num_rotations, self.mlp.activation)

    def forward(self, xyz: Tensor, features: Tensor | None = None, index: Tensor | None = None):
        self._check_features(xyz, features)
        index, new_xyz, neighbor_index, rel_xyz = self._group(xyz, index)
        grouped = rotate_per_branch(rel_xyz, self.num_rotations)  # [B,S,G,k,3]
        if features is not None:
            neighbors = gather(features, neighbor_index)  # [B,S,k,C(,G)]
            if features.dim() == 4:
                _check_group_axis(features, self.num_rotations)
                neighbors = neighbors.movedim(-1, 2)
            else:
                neighbors = neighbors.unsqueeze(2).expand(-1, -1, self.num_rotations, -1, -1)
            grouped = torch.cat([grouped, neighbors], dim=-1)
        out = self.mlp(grouped).amax(dim=-2)  # [B,S,G,C']
        return new_xyz, self.mix(out.movedim(2, -1)), index


class MultiScaleSetAbstraction(nn.Module):
    """PointNet++ multi-scale grouping (MSG): one FPS, one SA per scale, features concatenated.

    ``scales`` are `SetAbstraction` layers (all plain or all `EquivariantSetAbstraction`) with the
    same ``npoint``; the first one's FPS picks the centres every scale groups around. forward as
    `SetAbstraction`, with C' = the sum of the scales' output channels (channel axis 2 for plain
    [B,S,C'] and equivariant [B,S,C',G] features alike).
    """

    def __init__(self, scales: Sequence[SetAbstraction]):
        super().__init__()
        if not scales or len({sa.npoint for sa in scales}) != 1 or len({sa.in_channels for sa in scales}) != 1:
            raise ValueError("multi-scale grouping needs at least one scale, all with the same npoint and in_channels")
        self.scales = nn.ModuleList(scales)
        self.npoint, self.in_channels = scales[0].npoint, scales[0].in_channels
        self.out_channels = sum(sa.out_channels for sa in scales)

    def forward(self, xyz: Tensor, features: Tensor | None = None, index: Tensor | None = None):
        new_xyz, first, index = self.scales[0](xyz, features, index)
        outputs = [first] + [sa(xyz, features, index)[1] for sa in self.scales[1:]]
        return new_xyz, torch.cat(outputs, dim=2), index


class FeaturePropagation(nn.Module):
    """PointNet++ FP: inverse-distance 3-NN interpolation, concat skip features, shared MLP.

    forward(query_xyz [B,Q,3], known_xyz [B,M,3], known_features [B,M,C], skip_features [B,Q,Cs]
    or None) -> [B,Q,C'] with C = in_channels, Cs = skip_channels, C' = mlp_channels[-1].
    """

    def __init__(
        self, in_channels: int, skip_channels: int, mlp_channels: Sequence[int], activation: nn.Module | None = None
    ):
        super().__init__()
        self.in_channels, self.skip_channels = in_channels, skip_channels
        self.mlp = SharedMLP([in_channels + skip_channels, *mlp_channels], activation)
        self.out_channels = self.mlp.channels[-1]

    def _interpolate_and_concat(self, query_xyz, known_xyz, known_features, skip_features, channel_dim):
        if known_features.shape[channel_dim] != self.in_channels:
            raise ValueError(
                f"{type(self).__name__} expects {self.in_channels} coarse channels, got {known_features.shape[channel_dim]}"
            )
        skip = 0 if skip_features is None else skip_features.shape[channel_dim]
        if skip != self.skip_channels:
            raise ValueError(f"{type(self).__name__} expects {self.skip_channels} skip channels, got {skip}")
        out = three_interpolate(query_xyz, known_xyz, known_features)
        if skip_features is not None:
            out = torch.cat([out, skip_features], dim=channel_dim)
        return out

    def forward(self, query_xyz, known_xyz, known_features, skip_features=None):
        return self.mlp(self._interpolate_and_concat(query_xyz, known_xyz, known_features, skip_features, -1))


class EquivariantFeaturePropagation(FeaturePropagation):
    """C_N-equivariant FP: interpolation weights are rotation invariant, so interpolate every branch,
    concat the skip branches, apply the MLP shared over branches, then mix the group axis.

    forward(query_xyz [B,Q,3], known_xyz [B,M,3], known_features [B,M,C,G], skip_features
    [B,Q,Cs,G], plain [B,Q,Cs] (the input points' invariant features, seen by every branch) or
    None) -> [B,Q,C',G].
    """

    def __init__(
        self,
        in_channels: int,
        skip_channels: int,
        mlp_channels: Sequence[int],
        num_rotations: int,
        activation: nn.Module | None = None,
    ):
        super().__init__(in_channels, skip_channels, mlp_channels, activation)
        self.num_rotations = num_rotations
        self.mix = GroupMixBlock(self.out_channels, num_rotations, activation)

    def forward(self, query_xyz, known_xyz, known_features, skip_features=None):
        _check_group_axis(known_features, self.num_rotations)
        if skip_features is not None and skip_features.dim() == 3:
            skip_features = skip_features.unsqueeze(-1).expand(-1, -1, -1, self.num_rotations)
        if skip_features is not None:
            _check_group_axis(skip_features, self.num_rotations)
        x = self._interpolate_and_concat(query_xyz, known_xyz, known_features, skip_features, -2)
        return self.mix(self.mlp(x.movedim(-1, -2)).movedim(-1, -2))


def _check_group_axis(features: Tensor, num_rotations: int) -> None:
    if features.dim() != 4 or features.shape[-1] != num_rotations:
        raise ValueError(f"expected equivariant features [B,N,C,{num_rotations}], got {list(features.shape)}")
