"""Tiny detector/experiment configs shared by the detector tests (seconds, not minutes)."""

from eon.models.votenet.config import VoteNetConfig
from eon.models.backbones import KPConvBackboneConfig, PointNet2BackboneConfig

TINY_KPCONV = KPConvBackboneConfig(
    npoints=(256, 128, 64), radii=(0.3, 0.6, 1.2), nsamples=(16, 12, 8), channels=(8, 8, 16), fp_channels=16,
    num_seeds=256,
)
TINY_POINTNET2 = PointNet2BackboneConfig(
    npoints=(256, 128, 64), radii=(0.3, 0.6, 1.2), nsamples=(16, 12, 8),
    sa_channels=((8, 16), (16, 16), (16, 32)), fp_channels=((32,), (16,)),
)

TINY_OVERRIDES = [
    "data.num_points=2048", "data.max_objects=16",
    "model.num_proposals=16", "model.aggregation_channels=[16,16]", "model.seed_head_channels=[16]",
    "model.kpconv.npoints=[256,128,64]", "model.kpconv.radii=[0.3,0.6,1.2]", "model.kpconv.nsamples=[16,12,8]",
    "model.kpconv.channels=[8,8,16]", "model.kpconv.fp_channels=16", "model.kpconv.num_seeds=256",
    "model.pointnet2.npoints=[256,128,64]", "model.pointnet2.radii=[0.3,0.6,1.2]", "model.pointnet2.nsamples=[16,12,8]",
    "model.pointnet2.sa_channels=[[8,16],[16,16],[16,32]]", "model.pointnet2.fp_channels=[[32],[16]]",
    "data.procedural.num_train_scenes=8", "data.procedural.num_val_scenes=2",
]
# a whole tiny training: 2 epochs of 2 steps (each logged), evaluated after each epoch (on 2 val and 2 unusual rooms)
TINY_EVALUATED_TRAINING = [*TINY_OVERRIDES, "train.epochs=2", "train.batch_size=2", "train.log_every=1",
                           "data.procedural.num_train_scenes=4", "eval.every_epochs=1"]


def tiny_config(detector: str = "eon_votenet", backbone: str = "kpconv", num_rotations: int = 4, **kwargs) -> VoteNetConfig:
    return VoteNetConfig(
        detector=detector, backbone=backbone, num_rotations=num_rotations, kpconv=TINY_KPCONV, pointnet2=TINY_POINTNET2,
        num_proposals=16, aggregation_channels=(16, 16), seed_head_channels=(16,), **kwargs,
    )
