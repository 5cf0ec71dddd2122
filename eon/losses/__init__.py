"""Losses as TensorDict modules writing scalars under ("loss", name)."""

from eon.losses.detection import AuxiliaryLoss, DetectionLoss, SeedLoss, VoteNetLoss

__all__ = ["VoteNetLoss", "SeedLoss", "DetectionLoss", "AuxiliaryLoss"]
