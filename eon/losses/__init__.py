"""Losses as TensorDict modules writing scalars under ("loss", name)."""

from eon.losses.detection import DetectionLoss, SeedLoss, VoteNetLoss

__all__ = ["VoteNetLoss", "SeedLoss", "DetectionLoss"]
