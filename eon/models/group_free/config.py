"""Group-Free-3D / EON-Liu et al. configuration: one dataclass per constructor, validated on construction."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from eon.models.backbones import PointNet2BackboneConfig


GROUP_FREE_DETECTORS = ("group_free", "eon_group_free")


def _authors_backbone() -> PointNet2BackboneConfig:
    # the authors' SA widths and 288-channel seeds (1024 of them: the second SA level)
    return PointNet2BackboneConfig(fp_channels=((256, 256), (256, 288)))


@dataclass
class GroupFreeConfig:
    """Everything `build_group_free` needs besides the dataset's mean box sizes (defaults: the
    authors' ScanNet model, 6 decoder layers).

    ``num_queries`` seeds picked by KPS; ``num_layers`` decoder layers of ``num_heads`` heads,
    FFN width ``ffn_channels``, ``dropout``; ``position``: ``absolute`` (the authors' learned
    embeddings of absolute xyz; not equivariant; the default of ``group_free``) or ``relative``
    (attention biases in each query's frame, MLPs of width ``position_hidden``; the default of,
    and required by, ``eon_group_free``).
    """

    detector: Literal["group_free", "eon_group_free"] = "eon_group_free"
    pointnet2: PointNet2BackboneConfig = field(default_factory=_authors_backbone)
    num_rotations: int = 4
    num_classes: int = 10
    input_features: int = 1
    suspension: Literal["soft", "hard"] = "soft"
    seed_head_channels: tuple[int, ...] = (64, 64, 64)
    num_queries: int = 256
    num_layers: int = 6
    num_heads: int = 8
    ffn_channels: int = 2048
    dropout: float = 0.1
    position: Literal["absolute", "relative"] | None = None  # None: absolute for group_free, relative for EON
    position_hidden: int = 32
    num_heading_bins: int = 12
    conf_threshold: float = 0.05
    nms_iou: float = 0.25
    per_class_proposals: bool = True
    per_class_sizes: bool = True

    def __post_init__(self):
        if self.position is None:
            self.position = "absolute" if self.detector == "group_free" else "relative"
        if self.num_rotations < 1:
            raise ValueError(f"num_rotations must be >= 1, got {self.num_rotations}")
        if self.detector == "group_free" and self.num_rotations != 1:
            raise ValueError("detector 'group_free' has a plain backbone: set num_rotations: 1")
        if self.detector == "eon_group_free" and self.position != "relative":
            raise ValueError("eon_group_free needs position: relative (absolute xyz embeddings break equivariance)")
        counts = dict(num_classes=self.num_classes, num_heading_bins=self.num_heading_bins, num_queries=self.num_queries,
                      num_layers=self.num_layers, num_heads=self.num_heads, ffn_channels=self.ffn_channels,
                      position_hidden=self.position_hidden)
        small = [f"{k}={v}" for k, v in counts.items() if v < 1]
        if small:
            raise ValueError(f"counts must be >= 1, got {', '.join(small)}")
        if self.seed_channels % self.num_heads:
            raise ValueError(f"the seed width {self.seed_channels} must be divisible by num_heads={self.num_heads}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")
        if not 0.0 <= self.conf_threshold < 1.0 or not 0.0 < self.nms_iou <= 1.0:
            raise ValueError("conf_threshold must be in [0, 1) and nms_iou in (0, 1]")
        if self.per_class_sizes and not self.per_class_proposals:
            raise ValueError("per_class_sizes needs per_class_proposals: true (one box copy per class)")

    @property
    def seed_channels(self) -> int:
        return self.pointnet2.fp_channels[-1][-1]

    @property
    def equivariant(self) -> bool:
        return self.detector == "eon_group_free"


@dataclass
class GroupFreeLossConfig:
    """Arguments of `eon.models.group_free.loss.GroupFreeLoss` / `SeedLoss` / `DetectionLoss`."""

    kps_weight: float = 0.8
    kps_positives: int = 4
    objectness_weight: float = 0.1
    semantic_weight: float = 0.1
    center_delta: float = 0.04
    size_delta: float = 0.111
    focal_alpha: float = 0.25
    focal_gamma: float = 2.0
    seed_weight: float = 0.1  # EON's foreground + orientation seed terms (not given for EON-Liu; EON-VoteNet's)
    background_weight: float = 0.25
    foreground_weight: float = 1.0
    scale: float = 10.0

    def __post_init__(self):
        negative = [f"{k}={v}" for k, v in vars(self).items() if isinstance(v, float) and v < 0]
        if negative:
            raise ValueError(f"loss settings must be >= 0, got {', '.join(negative)}")
        if self.kps_positives < 1 or self.center_delta <= 0 or self.size_delta <= 0:
            raise ValueError("kps_positives must be >= 1 and center_delta, size_delta > 0")
