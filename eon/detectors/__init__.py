"""Detector graphs built from configs."""

from eon.detectors.config import DetectorConfig, KPConvBackboneConfig, LossConfig, PointNet2BackboneConfig
from eon.detectors.votenet import build_backbone, build_detector, build_loss

__all__ = ["DetectorConfig", "KPConvBackboneConfig", "PointNet2BackboneConfig", "LossConfig",
           "build_backbone", "build_detector", "build_loss"]
