"""The backbone configurations every detector family shares: one dataclass per backbone constructor."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from eon.nn.backbones import sa_scales


@dataclass
class KPConvBackboneConfig:
    """Arguments of `eon.nn.backbones.KPConvBackbone` (defaults: the authors' EON-VoteNet)."""

    npoints: tuple[int, ...] = (2048, 1024, 512, 256, 128, 64)
    radii: tuple[float, ...] = (0.2, 0.4, 0.8, 1.2, 1.5, 1.8)
    nsamples: tuple[int, ...] = (64, 32, 16, 16, 12, 12)
    channels: tuple[int, ...] = (32, 32, 64, 64, 64, 128)
    fp_channels: int = 64
    num_seeds: int = 1024
    impl: Literal["dense", "sparse"] = "dense"  # the KPConv contraction (`eon.nn.kpconv`): same results

    def __post_init__(self):
        lengths = {len(self.npoints), len(self.radii), len(self.nsamples), len(self.channels)}
        if len(lengths) != 1:
            raise ValueError("npoints, radii, nsamples and channels must have the same length")
        if self.num_seeds not in self.npoints:
            raise ValueError(f"num_seeds={self.num_seeds} must be one of npoints {self.npoints}")


@dataclass
class PointNet2BackboneConfig:
    """Arguments of `eon.nn.backbones.PointNet2Backbone` (defaults: VoteNet's original).

    A multi-scale SA layer gives a list of radii, a list of nsamples and one MLP per radius, e.g.
    ``radii: [[0.1, 0.5], ...]``, ``nsamples: [[16, 32], ...]``, ``sa_channels: [[[16, 16, 32],
    [32, 32, 64]], ...]``. As many FP layers as SA layers propagate back to every input point.
    """

    npoints: tuple[int, ...] = (2048, 1024, 512, 256)
    radii: tuple[float | tuple[float, ...], ...] = (0.2, 0.4, 0.8, 1.2)
    nsamples: tuple[int | tuple[int, ...], ...] = (64, 32, 16, 16)
    sa_channels: tuple[tuple[int, ...] | tuple[tuple[int, ...], ...], ...] = (
        (64, 64, 128), (128, 128, 256), (128, 128, 256), (128, 128, 256))
    fp_channels: tuple[tuple[int, ...], ...] = ((256, 256), (256, 256))

    def __post_init__(self):
        lengths = {len(self.npoints), len(self.radii), len(self.nsamples), len(self.sa_channels)}
        if len(lengths) != 1:
            raise ValueError("npoints, radii, nsamples and sa_channels must have the same length")
        for i in range(len(self.npoints)):
            sa_scales(i, self.radii[i], self.nsamples[i], self.sa_channels[i])
        if len(self.fp_channels) > len(self.npoints):
            raise ValueError(f"{len(self.fp_channels)} FP layers need at least as many SA layers ({len(self.npoints)})")
