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

import torch
from tensordict.nn import TensorDictSequential
from torch import Tensor

from eon.models.group_free.config import GroupFreeConfig, GroupFreeLossConfig
from eon.geometry.box_coder import BoxCoder
from eon.stages.losses import DetectionLoss, SeedLoss
from eon.models.group_free.loss import GroupFreeLoss
from eon.stages.suspension import InvariantPooling, Suspension
from eon.stages.postprocess import PostProcess
from eon.stages.proposal import ProposalHead
from eon.stages.seeds import SeedExtraction
from eon.models.group_free.decoder import DecoderTransformer, GroupFreeDecoder, QueryProposal
from eon.models.group_free.kps import CandidateSampling
from eon.nn.backbones import PointNet2Backbone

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
