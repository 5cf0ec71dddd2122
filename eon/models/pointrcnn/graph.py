"""PointRCNN (Shi et al. 2019, as in OpenPCDet v0.3) and EON-PointRCNN as one TensorDict graph.

    seeds -> suspension -> point_head -> point_resumption -> roi_selection -> roi_sampling
          -> roi_pooling -> refinement -> postprocess

(``roi_sampling`` draws the training RoIs and their gt assignment; in eval mode it is the identity.)

| detector       | seeds (PointNet++)        | suspension                  | stage-one box frame |
|----------------|---------------------------|-----------------------------|---------------------|
| pointrcnn      | plain (G = 1)             | `Suspension` with N = 1     | scene frame         |
| eon_pointrcnn  | equivariant over C_N      | `Suspension` over C_N       | seed's g~           |

With N = 1 the suspension is the identity on the features plus PointRCNN's foreground
(segmentation) head, so ``pointrcnn`` is exactly PointRCNN; ``eon_pointrcnn`` predicts every
stage-one box in its seed's object frame g~ and resumes it into the scene frame. A RoI's
orientation is the g~ of the seed that proposed it; stage two works in the RoI's canonical frame,
so it is invariant by construction and the refined boxes rotate with the scene.
"""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictSequential
from torch import Tensor

from eon.models.pointrcnn.config import PointRCNNConfig, PointRCNNLossConfig
from eon.geometry.box_coder import BoxCoder
from eon.models.pointrcnn.loss import PointRCNNLoss
from eon.stages.postprocess import PostProcess
from eon.stages.seeds import SeedExtraction
from eon.stages.suspension import Suspension
from eon.models.pointrcnn.points import BinCoder, PointBoxHead, PointHead, PointResumption
from eon.models.pointrcnn.refine import Refinement, RefinementNet
from eon.models.pointrcnn.roi import RoIPooling, RoISelection
from eon.nn.backbones import PointNet2Backbone

def build_pointrcnn(config: PointRCNNConfig, mean_sizes: Tensor) -> TensorDictSequential:
    """The PointRCNN / EON-PointRCNN graph; ``mean_sizes`` [num_classes,3] anchors the sizes."""
    mean_sizes = torch.as_tensor(mean_sizes, dtype=torch.float32)
    if mean_sizes.shape != (config.num_classes, 3):
        raise ValueError(f"mean_sizes must be [{config.num_classes},3] (one row per class), got {list(mean_sizes.shape)}")
    n, c, b = config.num_rotations, config.seed_channels, config.pointnet2
    loc_coder = BinCoder(config.loc_scope, config.loc_bin_size)
    box_coder = BoxCoder(config.num_heading_bins, mean_sizes)
    r = config.refinement
    backbone = PointNet2Backbone(
        config.input_features, num_rotations=n, npoints=b.npoints, radii=b.radii, nsamples=b.nsamples,
        sa_channels=b.sa_channels, fp_channels=b.fp_channels,
    )
    stages = {
        "seeds": SeedExtraction(backbone),
        "suspension": Suspension(c, n, mode=config.suspension, hidden=config.seed_head_channels),
        "point_head": PointHead(PointBoxHead(c, config.num_classes, loc_coder.num_bins, config.num_heading_bins,
                                             config.point_head_channels)),
        "point_resumption": PointResumption(loc_coder, box_coder, n),
        "roi_selection": RoISelection(config.num_candidates, config.num_rois, config.roi_nms_iou,
                                      num_train_rois=config.num_train_rois),
        "roi_sampling": config.roi_sampling.build(),
        "roi_pooling": RoIPooling(config.pool_points, config.pool_margin, config.depth_normalizer),
        "refinement": Refinement(
            RefinementNet(c, r.npoints, r.radii, r.nsamples, r.sa_channels, r.global_channels, r.xyz_channels),
            r.head_channels,
        ),
        "postprocess": PostProcess(config.conf_threshold, config.nms_iou, per_class_proposals=False),
    }
    return TensorDictSequential(stages)


def build_pointrcnn_loss(config: PointRCNNConfig, loss: PointRCNNLossConfig, detector: TensorDictSequential) -> PointRCNNLoss:
    """The training loss of a graph built by `build_pointrcnn` (shares its coders)."""
    resumption = detector["point_resumption"]
    return PointRCNNLoss(
        resumption.loc_coder, resumption.box_coder, config.num_rotations,
        focal_alpha=loss.focal_alpha, focal_gamma=loss.focal_gamma, reg_iou=loss.reg_iou,
        segmentation_balance=loss.segmentation_balance,
        confidence_iou=loss.confidence_iou, confidence_target=loss.confidence_target,
        weights={
            "segmentation": loss.segmentation_weight, "orientation": loss.orientation_weight,
            "point_class": loss.point_class_weight, "point_box": loss.point_box_weight,
            "rcnn_confidence": loss.rcnn_confidence_weight, "rcnn_box": loss.rcnn_box_weight,
            "rcnn_corner": loss.corner_weight,
        },
    )
