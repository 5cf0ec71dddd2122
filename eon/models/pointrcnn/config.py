"""PointRCNN / EON-PointRCNN configuration: one dataclass per constructor, validated on construction."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from eon.models.backbones import PointNet2BackboneConfig
from eon.models.pointrcnn.points import BinCoder
from eon.models.pointrcnn.roi import RoISampling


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
    """Arguments of `eon.models.pointrcnn.refine.RefinementNet` (defaults: OpenPCDet's head)."""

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
    """Arguments of `eon.models.pointrcnn.roi.RoISampling` (defaults: OpenPCDet's PointRCNN).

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
    """Arguments of `eon.models.pointrcnn.loss.PointRCNNLoss`."""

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
    # "class": each class's foreground points weigh as much in the segmentation loss as another's
    # (a car owns ~20x a pedestrian's points); "none": every point alike (PointRCNN)
    segmentation_balance: Literal["none", "class"] = "none"

    def __post_init__(self):
        negative = [f"{name}={value}" for name, value in vars(self).items() if name.endswith("_weight") and value < 0]
        if negative:
            raise ValueError(f"loss weights must be >= 0, got {', '.join(negative)}")
        low, high = self.confidence_iou
        if not 0.0 <= low < high <= 1.0 or not 0.0 < self.reg_iou < 1.0:
            raise ValueError("need 0 <= confidence_iou[0] < confidence_iou[1] <= 1 and reg_iou in (0, 1)")
