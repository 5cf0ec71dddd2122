"""Detector configuration: one dataclass per constructor, validated on construction."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from eon.models.backbones import KPConvBackboneConfig, PointNet2BackboneConfig

VOTENET_DETECTORS = ("votenet", "eon_votenet", "ion_votenet", "pre_eon_votenet", "full_eon_votenet", "votenet_nocs")


@dataclass
class VoteNetConfig:
    """Everything `eon.models.votenet.graph.build_votenet` needs besides the dataset's mean box sizes.

    detector: which graph (see `eon.models.votenet.graph`): ``votenet`` (plain backbone),
    ``eon_votenet``, ``ion_votenet`` (equivariant seeds max-pooled, no suspension),
    ``pre_eon_votenet`` (suspension one backbone layer earlier), ``full_eon_votenet``
    (equivariant through aggregation, decomposed at the proposal), ``votenet_nocs`` (VoteNet with
    a NOCS head whose pose estimate refines the heading).
    """

    detector: Literal["votenet", "eon_votenet", "ion_votenet", "pre_eon_votenet", "full_eon_votenet", "votenet_nocs"] = "eon_votenet"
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
class VoteNetLossConfig:
    """Arguments of `eon.stages.losses.VoteNetLoss` / `SeedLoss` / `DetectionLoss` (authors' defaults)."""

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
