"""The VoteNet family as one TensorDict graph: every variant is the same sequence of named stages
with different stages plugged in.

    seeds -> suspension -> voting -> aggregation -> proposal -> resumption -> postprocess

| detector          | seeds (backbone)            | suspension                   | region orientation |
|-------------------|-----------------------------|------------------------------|--------------------|
| votenet           | plain (G = 1)               | InvariantPooling             | none (scene frame) |
| eon_votenet       | equivariant over C_N        | Suspension                   | mode of seeds' g~  |
| ion_votenet       | equivariant over C_N        | InvariantPooling             | none               |
| pre_eon_votenet   | equivariant but the last FP | PreSuspension (level before) | mode of seeds' g~  |
| full_eon_votenet  | equivariant over C_N        | RegionSuspension (*)         | region head        |
| votenet_nocs      | plain (G = 1)               | InvariantPooling             | none (**)          |

(*) after equivariant voting and aggregation: seeds -> voting -> aggregation -> suspension -> ...
(**) a "nocs" stage after resumption replaces the heading by the NOCS pose estimate.

With N = 1 `eon_votenet` computes exactly VoteNet's function (the suspension of a single branch
is the identity and every rotation is the identity) plus a foreground head.
"""

from __future__ import annotations

from dataclasses import replace

import torch
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torch import Tensor

from eon.models.votenet.config import VoteNetConfig, VoteNetLossConfig
from eon.geometry.box_coder import BoxCoder
from eon.stages.losses import AuxiliaryLoss, DetectionLoss, SeedLoss, VoteNetLoss
from eon.stages.suspension import InvariantPooling, Suspension
from eon.stages.postprocess import PostProcess
from eon.stages.proposal import Proposal
from eon.stages.proposal import ProposalHead
from eon.stages.resumption import Resumption
from eon.stages.seeds import SeedExtraction
from eon.models.votenet.aggregation import VoteAggregation
from eon.models.votenet.voting import Voting
from eon.models.votenet.ablations.losses import NocsLoss, RegionOrientationLoss
from eon.models.votenet.ablations.full_eon import EquivariantAggregation, EquivariantVoting, RegionSuspension
from eon.models.votenet.ablations.nocs import NocsHead
from eon.models.votenet.ablations.pre_suspension import PreSeedExtraction, PreSuspension, plain_last_layer
from eon.nn.backbones import KPConvBackbone, PointNet2Backbone


def build_backbone(config: VoteNetConfig):
    n = config.num_rotations
    if config.backbone == "kpconv":
        c = config.kpconv
        return KPConvBackbone(
            config.input_features, num_rotations=n, npoints=c.npoints, radii=c.radii, nsamples=c.nsamples,
            channels=c.channels, fp_channels=c.fp_channels, num_seeds=c.num_seeds, impl=c.impl,
        )
    c = config.pointnet2
    return PointNet2Backbone(
        config.input_features, num_rotations=n, npoints=c.npoints, radii=c.radii, nsamples=c.nsamples,
        sa_channels=c.sa_channels, fp_channels=c.fp_channels,
    )


def build_votenet(config: VoteNetConfig, mean_sizes: Tensor) -> TensorDictSequential:
    """The detector graph for ``config``; ``mean_sizes`` [num_classes,3] anchors the size coding."""
    mean_sizes = torch.as_tensor(mean_sizes, dtype=torch.float32)
    if mean_sizes.shape != (config.num_classes, 3):
        raise ValueError(f"mean_sizes must be [{config.num_classes},3] (one row per class), got {list(mean_sizes.shape)}")
    n = config.num_rotations
    channels = config.seed_channels
    box_coder = BoxCoder(config.num_heading_bins, mean_sizes)
    uses_suspension = config.detector in ("eon_votenet", "pre_eon_votenet")

    if config.detector == "full_eon_votenet":  # equivariant up to the proposal
        stages = {
            "seeds": SeedExtraction(build_backbone(config)),
            "voting": EquivariantVoting(channels, n),
            "aggregation": EquivariantAggregation(
                channels, config.num_proposals, n, radius=config.aggregation_radius,
                num_samples=config.aggregation_samples, mlp=config.aggregation_channels, sampling=config.vote_sampling,
            ),
            "suspension": RegionSuspension(config.aggregation_channels[-1], n, hidden=config.seed_head_channels),
        }
    else:
        if config.detector == "pre_eon_votenet":  # suspension one backbone layer earlier
            seeds = PreSeedExtraction(build_backbone(config))
            last = plain_last_layer(build_backbone(replace(config, num_rotations=1)).fp_layers[-1], n)
            stages = {"seeds": seeds, "suspension": PreSuspension(
                seeds.pre_channels, last, n, mode=config.suspension, hidden=config.seed_head_channels)}
        elif uses_suspension:
            stages = {"seeds": SeedExtraction(build_backbone(config)), "suspension": Suspension(
                channels, n, mode=config.suspension, oracle_orientation=config.oracle_orientation,
                oracle_segmentation=config.oracle_segmentation, hidden=config.seed_head_channels,
            )}
        else:
            stages = {"seeds": SeedExtraction(build_backbone(config)), "suspension": InvariantPooling()}
        stages["voting"] = Voting(channels, n)
        stages["aggregation"] = VoteAggregation(
            channels, config.num_proposals, n, radius=config.aggregation_radius, num_samples=config.aggregation_samples,
            mlp=config.aggregation_channels, sampling=config.vote_sampling, use_orientation=uses_suspension,
        )
    stages["proposal"] = Proposal(
        ProposalHead(config.aggregation_channels[-1], config.num_classes, config.num_heading_bins, config.num_classes)
    )
    stages["resumption"] = Resumption(box_coder, n)
    if config.detector == "votenet_nocs":
        stages["nocs"] = NocsHead(config.aggregation_channels[-1])
    stages["postprocess"] = PostProcess(
        config.conf_threshold, config.nms_iou, config.per_class_proposals, config.per_class_sizes)
    return TensorDictSequential(stages)


def build_votenet_loss(config: VoteNetConfig, loss: VoteNetLossConfig, detector: TensorDictSequential) -> TensorDictModuleBase:
    """The training loss of a detector built by `build_votenet` (shares its box coder)."""
    box_coder = detector["resumption"].box_coder
    detection = VoteNetLoss(
        box_coder, config.num_rotations, near_threshold=loss.near_threshold, far_threshold=loss.far_threshold,
        objectness_weight=loss.objectness_weight, semantic_weight=loss.semantic_weight,
    )
    seed = None
    if isinstance(detector["suspension"], (Suspension, PreSuspension)):
        seed = SeedLoss(config.num_rotations, loss.background_weight, loss.foreground_weight)
    total = DetectionLoss(detection, seed, seed_weight=loss.seed_weight, scale=loss.scale)
    if config.detector == "full_eon_votenet":  # no seed heads: supervise the region orientation
        region = RegionOrientationLoss(config.num_rotations, loss.near_threshold)
        return AuxiliaryLoss(total, region, "region_orientation", loss.seed_weight)
    if config.detector == "votenet_nocs":
        return AuxiliaryLoss(total, NocsLoss(loss.near_threshold), "nocs", loss.nocs_weight)
    return total
