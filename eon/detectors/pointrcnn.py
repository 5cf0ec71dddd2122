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

from dataclasses import dataclass, field
from typing import Literal

import torch
from tensordict.nn import TensorDictSequential
from torch import Tensor

from eon.detectors.config import PointNet2BackboneConfig
from eon.geometry.box_coder import BoxCoder
from eon.losses.pointrcnn import PointRCNNLoss
from eon.modules import PostProcess, SeedExtraction, Suspension
from eon.modules.pointrcnn_points import BinCoder, PointBoxHead, PointHead, PointResumption
from eon.modules.pointrcnn_refine import Refinement, RefinementNet
from eon.modules.pointrcnn_roi import RoIPooling, RoISampling, RoISelection
from eon.nn.backbones import PointNet2Backbone

POINTRCNN_DETECTORS = ("pointrcnn", "eon_pointrcnn")


def _kitti_backbone() -> PointNet2BackboneConfig:
    # OpenPCDet's PointRCNN backbone: two scales per SA layer, FP back to every input point
    return PointNet2BackboneConfig(
        npoints=(4096, 1024, 256, 64), radii=((0.1, 0.5), (0.5, 1.0), (1.0, 2.0), (2.0, 4.0)),
        nsamples=((16, 32), (16, 32), (16, 32), (16, 32)),
        sa_channels=(((16, 16, 32), (32, 32, 64)), ((64, 64, 128), (64, 96, 128)),
                     ((128, 196, 256), (128, 196, 256)), ((256, 256, 512), (256, 384, 512))),
        fp_channels=((512, 512), (512, 512), (256, 256), (128, 128)),
    )


@dataclass
class RefinementConfig:
    """Arguments of `eon.modules.pointrcnn_refine.RefinementNet` (defaults: OpenPCDet's head)."""

    npoints: tuple[int, ...] = (128, 32)
    radii: tuple[float, ...] = (0.2, 0.4)
    nsamples: tuple[int, ...] = (16, 16)
    sa_channels: tuple[tuple[int, ...], ...] = ((128, 128, 128), (128, 128, 256))
    global_channels: tuple[int, ...] = (256, 256, 512)
    xyz_channels: int = 128
    head_channels: tuple[int, ...] = (256, 256)

    def __post_init__(self):
        if not len(self.npoints) == len(self.radii) == len(self.nsamples) == len(self.sa_channels):
            raise ValueError("refinement npoints, radii, nsamples and sa_channels must have the same length")


@dataclass
class RoISamplingConfig:
    """Arguments of `eon.modules.pointrcnn_roi.RoISampling` (defaults: OpenPCDet's PointRCNN).

    ``roi_per_scene`` RoIs per training scene, a ``fg_ratio`` share of them foreground (IoU >=
    ``fg_iou``), the background ``hard_bg_ratio`` hard (IoU in [``easy_bg_iou``, ``fg_iou``)) and
    the rest easy; ``by_class``: IoU only with gt of the RoI's class.
    """

    roi_per_scene: int = 128
    fg_ratio: float = 0.5
    fg_iou: float = 0.55
    easy_bg_iou: float = 0.1
    hard_bg_ratio: float = 0.8
    by_class: bool = True

    def __post_init__(self):
        self.build()  # validates

    def build(self) -> RoISampling:
        return RoISampling(self.roi_per_scene, self.fg_ratio, self.fg_iou, self.easy_bg_iou, self.hard_bg_ratio,
                           self.by_class)


@dataclass
class PointRCNNConfig:
    """Everything `build_pointrcnn` needs besides the dataset's mean box sizes (KITTI defaults).

    Stage one: bins of ``loc_bin_size`` within +-``loc_scope`` for x/y, ``num_heading_bins``
    heading bins. RoIs: the ``num_candidates`` best-scored points, BEV NMS at ``roi_nms_iou``,
    ``num_rois`` kept (``num_train_rois`` in training, then ``roi_sampling.roi_per_scene`` of those
    sampled). Pooling: ``pool_points`` seeds inside each RoI enlarged by ``pool_margin`` metres on
    every side. Detections: 3D NMS at ``nms_iou`` and ``conf_threshold``.
    """

    detector: Literal["pointrcnn", "eon_pointrcnn"] = "eon_pointrcnn"
    pointnet2: PointNet2BackboneConfig = field(default_factory=_kitti_backbone)
    num_rotations: int = 4
    num_classes: int = 3
    input_features: int = 1
    suspension: Literal["soft", "hard"] = "soft"
    seed_head_channels: tuple[int, ...] = (128, 128)
    point_head_channels: tuple[int, ...] = (128, 128)
    loc_scope: float = 3.0
    loc_bin_size: float = 0.5
    num_heading_bins: int = 12
    num_candidates: int = 512
    num_rois: int = 100
    num_train_rois: int = 512
    roi_sampling: RoISamplingConfig = field(default_factory=RoISamplingConfig)
    roi_nms_iou: float = 0.8
    pool_points: int = 512
    pool_margin: float = 1.0
    depth_normalizer: float = 70.0
    refinement: RefinementConfig = field(default_factory=RefinementConfig)
    conf_threshold: float = 0.1
    nms_iou: float = 0.1

    def __post_init__(self):
        if self.num_rotations < 1:
            raise ValueError(f"num_rotations must be >= 1, got {self.num_rotations}")
        if self.detector == "pointrcnn" and self.num_rotations != 1:
            raise ValueError("detector 'pointrcnn' has a plain backbone: set num_rotations: 1")
        counts = dict(num_classes=self.num_classes, num_heading_bins=self.num_heading_bins,
                      num_candidates=self.num_candidates, num_rois=self.num_rois,
                      num_train_rois=self.num_train_rois, pool_points=self.pool_points)
        small = [f"{k}={v}" for k, v in counts.items() if v < 1]
        if small:
            raise ValueError(f"counts must be >= 1, got {', '.join(small)}")
        if self.refinement.npoints and self.refinement.npoints[0] > self.pool_points:
            raise ValueError(f"refinement.npoints[0]={self.refinement.npoints[0]} exceeds pool_points={self.pool_points}")
        if not 0.0 < self.roi_nms_iou <= 1.0 or not 0.0 < self.nms_iou <= 1.0 or not 0.0 <= self.conf_threshold < 1.0:
            raise ValueError("roi_nms_iou and nms_iou must be in (0, 1], conf_threshold in [0, 1)")
        BinCoder(self.loc_scope, self.loc_bin_size)  # validates the bin layout

    @property
    def seed_channels(self) -> int:
        return self.pointnet2.fp_channels[-1][-1]

    @property
    def equivariant(self) -> bool:
        return self.detector == "eon_pointrcnn"


@dataclass
class PointRCNNLossConfig:
    """Arguments of `eon.losses.pointrcnn.PointRCNNLoss`."""

    focal_alpha: float = 0.25
    focal_gamma: float = 2.0
    segmentation_weight: float = 1.0
    orientation_weight: float = 1.0
    point_class_weight: float = 1.0
    point_box_weight: float = 1.0
    rcnn_confidence_weight: float = 1.0
    rcnn_box_weight: float = 1.0
    corner_weight: float = 1.0
    reg_iou: float = 0.55
    confidence_iou: tuple[float, float] = (0.45, 0.6)
    confidence_target: Literal["binary", "iou"] = "binary"

    def __post_init__(self):
        negative = [f"{name}={value}" for name, value in vars(self).items() if name.endswith("_weight") and value < 0]
        if negative:
            raise ValueError(f"loss weights must be >= 0, got {', '.join(negative)}")
        low, high = self.confidence_iou
        if not 0.0 <= low < high <= 1.0 or not 0.0 < self.reg_iou < 1.0:
            raise ValueError("need 0 <= confidence_iou[0] < confidence_iou[1] <= 1 and reg_iou in (0, 1)")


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
        confidence_iou=loss.confidence_iou, confidence_target=loss.confidence_target,
        weights={
            "segmentation": loss.segmentation_weight, "orientation": loss.orientation_weight,
            "point_class": loss.point_class_weight, "point_box": loss.point_box_weight,
            "rcnn_confidence": loss.rcnn_confidence_weight, "rcnn_box": loss.rcnn_box_weight,
            "rcnn_corner": loss.corner_weight,
        },
    )
