"""Seed-extraction backbones: a KPConv backbone (EON-VoteNet) and PointNet++ (VoteNet), each plain
(num_rotations=1) or C_N-equivariant.

Both are an encoder (SA layers, each downsampling by FPS) and a decoder (FP layers back to the
seed level), held as ``sa_layers`` / ``fp_layers`` ``nn.ModuleList``s, so a caller can run them
apart: ``encode`` returns every level, ``decode`` runs the first n FP layers (the PreEON ablation
suspends equivariance before the last layers). Features carry a group axis in every layer,
[B,S,C,G]; with num_rotations=1 G is 1, every branch rotation is the identity and the group mix
is skipped, so that network is exactly the plain one.

forward(xyz [B,P,3], features [B,P,F] or None when F=0) -> (seed_xyz [B,S,3], seed_features
[B,S,C,G], seed_index long [B,S] into the input points).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import Tensor, nn

from eon.nn.group_conv import GroupMixBlock
from eon.nn.kpconv import EquivariantKPConv
from eon.nn.mlp import batch_norm_channels
from eon.nn.pointnet2 import (
    EquivariantFeaturePropagation, EquivariantSetAbstraction, MultiScaleSetAbstraction, sample_and_group,
)
from eon.ops import all_finite, ball_query, gather, gather_by_branch, three_interpolate


class Level(NamedTuple):
    """One resolution of the encoder: xyz [B,S,3], features [B,S,C,G] (level 0: the input
    features [B,P,F] or None), index long [B,S] into the input points."""

    xyz: Tensor
    features: Tensor | None
    index: Tensor


def count_parameters(module: nn.Module) -> int:
    """Number of trainable parameters of a module."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


class KPConvBlock(nn.Module):
    """KPConv (equivariant when num_rotations > 1; ``impl`` its "dense" or "sparse" contraction)
    -> BatchNorm -> activation -> group mix.

    forward(rel_xyz [B,S,k,3], neighbor_features [B,S,G,k,C] (branch-major) or plain [B,S,k,C],
    valid_mask [B,S,k]) -> [B,S,C',G].
    """

    def __init__(self, in_channels, out_channels, radius, num_rotations, activation, num_kernel_points=15,
                 impl="dense"):
        super().__init__()
        self.conv = EquivariantKPConv(in_channels, out_channels, radius, num_rotations, num_kernel_points, impl)
        self.norm = nn.BatchNorm1d(out_channels)
        self.activation = activation
        self.mix = GroupMixBlock(out_channels, num_rotations, activation)

    def forward(self, rel_xyz: Tensor, neighbor_features: Tensor, valid_mask: Tensor | None = None) -> Tensor:
        x = batch_norm_channels(self.norm, self.conv(rel_xyz, neighbor_features, valid_mask), channel_dim=-2)
        return self.mix(self.activation(x))


def _valid_mask(count: Tensor, nsample: int) -> Tensor:
    return torch.arange(nsample, device=count.device) < count.unsqueeze(-1)


def _group(features: Tensor, neighbor_index: Tensor) -> Tensor:
    """Neighbourhoods of [B,P,C,G] features branch-major [B,S,G,k,C]; plain [B,P,C] -> [B,S,k,C]."""
    return gather_by_branch(features, neighbor_index) if features.dim() == 4 else gather(features, neighbor_index)


class KPConvSetAbstraction(nn.Module):
    """FPS -> ball query -> KPConvBlock. forward(xyz [B,P,3], features [B,P,C(,G)]) ->
    (new_xyz [B,S,3], new_features [B,S,C',G], index long [B,S] into xyz)."""

    def __init__(self, npoint, radius, nsample, in_channels, out_channels, num_rotations, activation,
                 num_kernel_points=15, impl="dense"):
        super().__init__()
        self.npoint, self.radius, self.nsample = npoint, float(radius), nsample
        self.block = KPConvBlock(in_channels, out_channels, radius, num_rotations, activation, num_kernel_points, impl)

    def forward(self, xyz: Tensor, features: Tensor):
        index, new_xyz, neighbor_index, count, rel_xyz = sample_and_group(xyz, self.npoint, self.radius, self.nsample)
        out = self.block(rel_xyz, _group(features, neighbor_index), _valid_mask(count, self.nsample))
        return new_xyz, out, index


class KPConvFeaturePropagation(nn.Module):
    """3-NN interpolation to the finer level, concat skip, then KPConvBlock over the finer level's
    own ball-query neighbourhoods (radius / nsample of that level, as in the paper's table).

    forward(query_xyz [B,Q,3], known_xyz [B,M,3], known_features [B,M,C,G], skip_features
    [B,Q,Cs,G]) -> [B,Q,C',G].
    """

    def __init__(self, radius, nsample, in_channels, out_channels, num_rotations, activation, num_kernel_points=15,
                 impl="dense"):
        super().__init__()
        self.radius, self.nsample = float(radius), nsample
        self.block = KPConvBlock(in_channels, out_channels, radius, num_rotations, activation, num_kernel_points, impl)

    def forward(self, query_xyz, known_xyz, known_features, skip_features):
        x = torch.cat([three_interpolate(query_xyz, known_xyz, known_features), skip_features], dim=-2)
        neighbor_index, count = ball_query(query_xyz, query_xyz, self.radius, self.nsample)
        rel_xyz = gather(query_xyz, neighbor_index) - query_xyz.unsqueeze(2)
        return self.block(rel_xyz, _group(x, neighbor_index), _valid_mask(count, self.nsample))


class _PointBackbone(nn.Module):
    """Shared encode/decode/forward; subclasses fill ``sa_layers`` and ``fp_layers``."""

    sa_layers: nn.ModuleList
    fp_layers: nn.ModuleList

    def __init__(self, in_channels: int, num_rotations: int):
        super().__init__()
        if not isinstance(in_channels, int) or in_channels < 0:
            raise ValueError(f"in_channels must be a non-negative integer, got {in_channels!r}")
        if not isinstance(num_rotations, int) or num_rotations < 1:
            raise ValueError(f"num_rotations must be a positive integer, got {num_rotations!r}")
        self.in_channels = in_channels
        self.num_rotations = num_rotations

    def _input_features(self, xyz: Tensor, features: Tensor | None) -> Tensor | None:
        return features

    def _validate(self, xyz: Tensor, features: Tensor | None) -> None:
        name = type(self).__name__
        if not torch.is_tensor(xyz) or xyz.dim() != 3 or xyz.shape[-1] != 3:
            raise ValueError(f"{name}: xyz must be [B,P,3], got {getattr(xyz, 'shape', type(xyz))}")
        if xyz.shape[1] == 0:
            raise ValueError(f"{name}: empty point cloud")
        if xyz.shape[1] < self.sa_layers[0].npoint:
            raise ValueError(f"{name}: {xyz.shape[1]} points, fewer than the {self.sa_layers[0].npoint} sampled by SA1")
        if not all_finite(xyz):
            raise ValueError(f"{name}: xyz contains NaN or inf")
        channels = 0 if features is None else features.shape[-1]
        if channels != self.in_channels:
            raise ValueError(f"{name} was built for {self.in_channels} input feature channels, got {channels}")
        if features is not None:
            if features.dim() != 3 or features.shape[:2] != xyz.shape[:2]:
                raise ValueError(f"{name}: features {list(features.shape)} do not match xyz {list(xyz.shape)}")
            if not all_finite(features):
                raise ValueError(f"{name}: features contain NaN or inf")

    def encode(self, xyz: Tensor, features: Tensor | None = None) -> list[Level]:
        """All levels: [input level, SA1 output, ..., SA_L output]."""
        self._validate(xyz, features)
        index = torch.arange(xyz.shape[1], device=xyz.device).expand(xyz.shape[0], -1)
        levels = [Level(xyz, self._input_features(xyz, features), index)]
        for sa in self.sa_layers:
            new_xyz, new_features, sampled = sa(levels[-1].xyz, levels[-1].features)
            levels.append(Level(new_xyz, new_features, levels[-1].index.gather(1, sampled)))
        return levels

    def decode(
        self, levels: Sequence[Level], num_fp_layers: int | None = None, start_layer: int = 0, current: Level | None = None
    ) -> Level:
        """Run FP layers ``start_layer .. start_layer + num_fp_layers - 1`` (default: all from the
        deepest level up) and return the level reached (the seed level when all run).

        FP layer i maps level ``L - i`` to level ``L - i - 1`` (skip: that level's features).
        ``current`` is the input of FP layer ``start_layer`` (default: the deepest level); with it a
        caller can run the first layers of one backbone and the rest of another (PreEON).
        """
        remaining = len(self.fp_layers) - start_layer
        n = remaining if num_fp_layers is None else num_fp_layers
        if not 0 <= start_layer <= len(self.fp_layers) or not 0 <= n <= remaining:
            raise ValueError(
                f"FP layers {start_layer}..{start_layer + n - 1} are out of range: {len(self.fp_layers)} FP layers"
            )
        if len(levels) != len(self.sa_layers) + 1:
            raise ValueError(f"expected {len(self.sa_layers) + 1} levels from encode, got {len(levels)}")
        if current is None:
            if start_layer != 0:
                raise ValueError("decode from a middle FP layer needs the current level")
            current = levels[-1]
        for i in range(start_layer, start_layer + n):
            target = levels[len(levels) - 2 - i]
            features = self.fp_layers[i](target.xyz, current.xyz, current.features, target.features)
            current = Level(target.xyz, features, target.index)
        return current

    def forward(self, xyz: Tensor, features: Tensor | None = None):
        seeds = self.decode(self.encode(xyz, features))
        return seeds.xyz, seeds.features, seeds.index


def _seed_level(npoints: Sequence[int], num_seeds: int) -> int:
    if num_seeds not in npoints:
        raise ValueError(f"num_seeds={num_seeds} must be one of the SA point counts {tuple(npoints)}")
    return list(npoints).index(num_seeds) + 1


def _check_lengths(**lists) -> None:
    lengths = {name: len(v) for name, v in lists.items()}
    if len(set(lengths.values())) != 1 or min(lengths.values()) < 1:
        raise ValueError(f"per-layer settings must have one equal, non-zero length, got {lengths}")


class KPConvBackbone(_PointBackbone):
    """EON-VoteNet's KPConv backbone (paper supplement, tables 1-2).

    SA layers: FPS to ``npoints[i]``, ball query ``radii[i]`` / ``nsamples[i]``, KPConvBlock to
    ``channels[i]``. FP layers from the deepest level back to the level of ``num_seeds`` points,
    ``fp_channels`` each, every one a KPConvBlock over its level's neighbourhood (defaults: FP at
    128, 256, 512, 1024 points; seeds 1024 x 64). With in_channels=0 the input feature is a
    constant 1 per point (KPConv needs a feature to weight). ``activation`` (default LeakyReLU(0.1)) is one
    module instance shared by every layer, so it should be stateless. ``impl`` ("dense" or
    "sparse") is every KPConv's contraction (`eon.nn.kpconv`): the same result and parameters.
    """

    def __init__(
        self,
        in_channels: int,
        num_rotations: int = 1,
        npoints: Sequence[int] = (2048, 1024, 512, 256, 128, 64),
        radii: Sequence[float] = (0.2, 0.4, 0.8, 1.2, 1.5, 1.8),
        nsamples: Sequence[int] = (64, 32, 16, 16, 12, 12),
        channels: Sequence[int] = (32, 32, 64, 64, 64, 128),
        fp_channels: int = 64,
        num_seeds: int = 1024,
        activation: nn.Module | None = None,
        num_kernel_points: int = 15,
        impl: str = "dense",
    ):
        super().__init__(in_channels, num_rotations)
        _check_lengths(npoints=npoints, radii=radii, nsamples=nsamples, channels=channels)
        seed_level = _seed_level(npoints, num_seeds)
        act = nn.LeakyReLU(0.1) if activation is None else activation
        kp = dict(num_rotations=num_rotations, activation=act, num_kernel_points=num_kernel_points, impl=impl)
        widths = [max(in_channels, 1), *channels]
        self.sa_layers = nn.ModuleList(
            KPConvSetAbstraction(npoints[i], radii[i], nsamples[i], widths[i], widths[i + 1], **kp)
            for i in range(len(npoints))
        )
        fp_layers, coarse = [], widths[-1]
        for level in range(len(npoints) - 1, seed_level - 1, -1):  # level l is SA l's output
            fp_layers.append(
                KPConvFeaturePropagation(radii[level - 1], nsamples[level - 1], coarse + widths[level], fp_channels, **kp)
            )
            coarse = fp_channels
        self.fp_layers = nn.ModuleList(fp_layers)
        self.out_channels = coarse

    def _input_features(self, xyz: Tensor, features: Tensor | None) -> Tensor:
        return xyz.new_ones(*xyz.shape[:2], 1) if features is None else features


class PointNet2Backbone(_PointBackbone):
    """VoteNet's PointNet++ backbone: SA1-SA4 then FP layers back up (defaults: seeds 1024 x 256).

    ``sa_channels[i]`` is SA i's MLP, ``fp_channels[j]`` FP j's MLP; FP j goes from level
    L - j to level L - j - 1 with that level's SA features as skip connection. With as many FP
    layers as SA layers the last one reaches the input points (PointRCNN: a feature for every
    point; its skip is the input features). A layer with several scales (multi-scale grouping,
    PointRCNN's backbone) gives a sequence for ``radii[i]`` and ``nsamples[i]`` and one MLP per
    scale in ``sa_channels[i]``; its output is the scales' features concatenated.
    ``activation`` (default ReLU) is one module instance shared by every layer, so it should be
    stateless.
    """

    def __init__(
        self,
        in_channels: int,
        num_rotations: int = 1,
        npoints: Sequence[int] = (2048, 1024, 512, 256),
        radii: Sequence[float | Sequence[float]] = (0.2, 0.4, 0.8, 1.2),
        nsamples: Sequence[int | Sequence[int]] = (64, 32, 16, 16),
        sa_channels: Sequence[Sequence[int] | Sequence[Sequence[int]]] = (
            (64, 64, 128), (128, 128, 256), (128, 128, 256), (128, 128, 256)),
        fp_channels: Sequence[Sequence[int]] = ((256, 256), (256, 256)),
        normalize_xyz: bool = True,
        activation: nn.Module | None = None,
    ):
        super().__init__(in_channels, num_rotations)
        _check_lengths(npoints=npoints, radii=radii, nsamples=nsamples, sa_channels=sa_channels)
        if len(fp_channels) > len(npoints):
            raise ValueError(f"{len(fp_channels)} FP layers need at least as many SA layers, got {len(npoints)}")
        act = nn.ReLU() if activation is None else activation
        layers, widths = [], [in_channels]
        for i, npoint in enumerate(npoints):
            scales = sa_scales(i, radii[i], nsamples[i], sa_channels[i])
            sa = [EquivariantSetAbstraction(npoint, radius, nsample, widths[i], mlp, num_rotations=num_rotations,
                                            normalize_xyz=normalize_xyz, activation=act)
                  for radius, nsample, mlp in scales]
            layers.append(MultiScaleSetAbstraction(sa) if isinstance(radii[i], Sequence) else sa[0])
            widths.append(layers[-1].out_channels)
        self.sa_layers = nn.ModuleList(layers)
        fp_layers, coarse = [], widths[-1]
        for j, mlp in enumerate(fp_channels):
            skip = widths[len(npoints) - 1 - j]
            fp_layers.append(EquivariantFeaturePropagation(coarse, skip, mlp, num_rotations, act))
            coarse = mlp[-1]
        self.fp_layers = nn.ModuleList(fp_layers)
        self.out_channels = coarse


def sa_scales(layer: int, radius, nsample, mlp) -> list[tuple[float, int, Sequence[int]]]:
    """One SA layer's (radius, nsample, mlp) per scale; single-scale settings give one entry."""
    if not isinstance(radius, Sequence):
        if isinstance(nsample, Sequence) or not all(isinstance(c, int) for c in mlp):
            raise ValueError(f"SA layer {layer + 1}: one radius needs one nsample and one MLP, got {nsample!r}, {mlp!r}")
        return [(radius, nsample, mlp)]
    if not isinstance(nsample, Sequence) or not len(radius) == len(nsample) == len(mlp) or not radius:
        raise ValueError(f"SA layer {layer + 1}: multi-scale grouping needs one nsample and one MLP per radius, "
                         f"got radii {radius!r}, nsamples {nsample!r}, MLPs {mlp!r}")
    if not all(isinstance(m, Sequence) for m in mlp):
        raise ValueError(f"SA layer {layer + 1}: multi-scale grouping needs one MLP (a list) per radius, got {mlp!r}")
    return list(zip(radius, nsample, mlp))
