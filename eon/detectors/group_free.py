"""Group-Free-3D (Liu et al., ICCV 2021; authors' code zeliu98/Group-Free-3D) and EON-Liu et al.
as one TensorDict graph:

    seeds -> suspension -> sampling -> proposal -> decoder -> postprocess

| detector        | seeds (PointNet++)   | suspension         | query frame  | positional terms  |
|-----------------|----------------------|--------------------|--------------|-------------------|
| group_free      | plain (G = 1)        | InvariantPooling   | scene frame  | absolute (authors') |
| eon_group_free  | equivariant over C_N | Suspension         | seed's g~    | relative, in the query frame |

``sampling`` is KPS (top-K seeds by a learned objectness), ``proposal`` the stage-0 head,
``decoder`` L transformer layers each with its own head; every stage's boxes are predicted in the
query frame and resumed into the scene frame; the output is the last layer's. With N = 1
``eon_group_free`` computes exactly ``group_free`` with ``position: relative`` plus a foreground
head (tests/detectors/test_group_free.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import torch
from tensordict.nn import TensorDictSequential
from torch import Tensor

from eon.detectors.config import PointNet2BackboneConfig
from eon.geometry.box_coder import BoxCoder
from eon.losses.detection import DetectionLoss, SeedLoss
from eon.losses.group_free import GroupFreeLoss
from eon.modules import InvariantPooling, PostProcess, ProposalHead, SeedExtraction, Suspension
from eon.modules.group_free import DecoderTransformer, GroupFreeDecoder, QueryProposal
from eon.modules.kps import CandidateSampling
from eon.nn.backbones import PointNet2Backbone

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
    """Arguments of `eon.losses.group_free.GroupFreeLoss` / `SeedLoss` / `DetectionLoss`."""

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


def build_group_free(config: GroupFreeConfig, mean_sizes: Tensor) -> TensorDictSequential:
    """The Group-Free / EON-Liu graph; ``mean_sizes`` [num_classes,3] anchors the size coding."""
    mean_sizes = torch.as_tensor(mean_sizes, dtype=torch.float32)
    if mean_sizes.shape != (config.num_classes, 3):
        raise ValueError(f"mean_sizes must be [{config.num_classes},3] (one row per class), got {list(mean_sizes.shape)}")
    n, c, b = config.num_rotations, config.seed_channels, config.pointnet2
    box_coder = BoxCoder(config.num_heading_bins, mean_sizes)
    backbone = PointNet2Backbone(config.input_features, num_rotations=n, npoints=b.npoints, radii=b.radii,
                                 nsamples=b.nsamples, sa_channels=b.sa_channels, fp_channels=b.fp_channels)

    def head():
        return ProposalHead(c, config.num_classes, config.num_heading_bins, config.num_classes, hidden=c)

    transformer = DecoderTransformer(c, config.num_layers, config.num_heads, config.ffn_channels, config.dropout,
                                     config.position, config.position_hidden)
    stages = {
        "seeds": SeedExtraction(backbone),
        "suspension": (Suspension(c, n, mode=config.suspension, hidden=config.seed_head_channels)
                       if config.equivariant else InvariantPooling()),
        "sampling": CandidateSampling(c, config.num_queries, use_orientation=config.equivariant),
        "proposal": QueryProposal(head(), box_coder, n),
        "decoder": GroupFreeDecoder(transformer, [head() for _ in range(config.num_layers)], box_coder, n),
        "postprocess": PostProcess(config.conf_threshold, config.nms_iou, config.per_class_proposals,
                                   config.per_class_sizes),
    }
    return TensorDictSequential(stages)


def build_group_free_loss(config: GroupFreeConfig, loss: GroupFreeLossConfig, detector: TensorDictSequential) -> DetectionLoss:
    """The training loss of a graph built by `build_group_free` (shares its box coder)."""
    detection = GroupFreeLoss(
        detector["proposal"].box_coder, config.num_rotations, config.num_layers + 1, kps_weight=loss.kps_weight,
        num_positives=loss.kps_positives, objectness_weight=loss.objectness_weight,
        semantic_weight=loss.semantic_weight, center_delta=loss.center_delta, size_delta=loss.size_delta,
        focal_alpha=loss.focal_alpha, focal_gamma=loss.focal_gamma,
    )
    seed = SeedLoss(config.num_rotations, loss.background_weight, loss.foreground_weight) if config.equivariant else None
    return DetectionLoss(detection, seed, seed_weight=loss.seed_weight, scale=loss.scale)
