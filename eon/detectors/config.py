"""Detector configuration: one dataclass per constructor, validated on construction."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from eon.nn.backbones import sa_scales

DetectorKind = Literal["votenet", "eon_votenet", "ion_votenet", "pre_eon_votenet", "full_eon_votenet", "votenet_nocs"]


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


@dataclass
class DetectorConfig:
    """Everything `eon.detectors.build_detector` needs besides the dataset's mean box sizes.

    detector: which graph (see `eon.detectors.votenet`): ``votenet`` (plain backbone),
    ``eon_votenet``, ``ion_votenet`` (equivariant seeds max-pooled, no suspension),
    ``pre_eon_votenet`` (suspension one backbone layer earlier), ``full_eon_votenet``
    (equivariant through aggregation, decomposed at the proposal), ``votenet_nocs`` (VoteNet with
    a NOCS head whose pose estimate refines the heading).
    """

    detector: DetectorKind = "eon_votenet"
    backbone: Literal["kpconv", "pointnet2"] = "kpconv"
    kpconv: KPConvBackboneConfig = field(default_factory=KPConvBackboneConfig)
    pointnet2: PointNet2BackboneConfig = field(default_factory=PointNet2BackboneConfig)
    num_rotations: int = 4
    num_classes: int = 10
    input_features: int = 1
    num_heading_bins: int = 12
    num_proposals: int = 256
    vote_sampling: Literal["vote_fps", "seed_fps"] = "vote_fps"
    aggregation_radius: float = 0.3
    aggregation_samples: int = 16
    aggregation_channels: tuple[int, ...] = (128, 128, 128)
    suspension: Literal["soft", "hard"] = "soft"
    oracle_orientation: bool = False
    oracle_segmentation: bool = False
    seed_head_channels: tuple[int, ...] = (64, 64, 64)
    conf_threshold: float = 0.05
    nms_iou: float = 0.25
    per_class_proposals: bool = True
    per_class_sizes: bool = True  # each per-class copy sized by its own class's size cluster (not in VoteNet)

    def __post_init__(self):
        if self.num_rotations < 1:
            raise ValueError(f"num_rotations must be >= 1, got {self.num_rotations}")
        if self.detector in ("votenet", "votenet_nocs") and self.num_rotations != 1:
            raise ValueError(f"detector {self.detector!r} has a plain backbone: set num_rotations: 1")
        if self.num_classes < 1 or self.num_heading_bins < 1 or self.num_proposals < 1:
            raise ValueError("num_classes, num_heading_bins and num_proposals must be positive")
        if self.aggregation_radius <= 0 or self.aggregation_samples < 1:
            raise ValueError("aggregation_radius must be > 0 and aggregation_samples >= 1")
        if not 0.0 <= self.conf_threshold < 1.0 or not 0.0 < self.nms_iou <= 1.0:
            raise ValueError("conf_threshold must be in [0, 1) and nms_iou in (0, 1]")
        if (self.oracle_orientation or self.oracle_segmentation) and self.detector != "eon_votenet":
            raise ValueError(f"oracles need a detector with suspension (eon_votenet), not {self.detector!r}")
        if self.per_class_sizes and not self.per_class_proposals:
            raise ValueError("per_class_sizes needs per_class_proposals: true (one box copy per class)")

    @property
    def seed_channels(self) -> int:
        if self.backbone == "kpconv":
            return self.kpconv.fp_channels
        return self.pointnet2.fp_channels[-1][-1]

    @property
    def equivariant(self) -> bool:
        return self.detector not in ("votenet", "votenet_nocs")


@dataclass
class LossConfig:
    """Arguments of `eon.losses.VoteNetLoss` / `SeedLoss` / `DetectionLoss` (authors' defaults)."""

    objectness_weight: float = 0.5
    semantic_weight: float = 0.1
    seed_weight: float = 0.1
    background_weight: float = 0.25
    foreground_weight: float = 1.0
    near_threshold: float = 0.3
    far_threshold: float = 0.6
    scale: float = 10.0
    nocs_weight: float = 1.0  # votenet_nocs: weight of the NOCS L1 term (scaled by ``scale`` like the rest)

    def __post_init__(self):
        if not 0 < self.near_threshold <= self.far_threshold:
            raise ValueError("need 0 < near_threshold <= far_threshold")
