"""Neural layers and backbones, plain and C_N-equivariant (tensor in, tensor out).

Plain features are [B,S,C]; equivariant features are [B,S,C,G] with the group axis last.
"""

from eon.nn.backbones import KPConvBackbone, Level, PointNet2Backbone, count_parameters
from eon.nn.group_conv import GroupConv, GroupMixBlock
from eon.nn.kpconv import EquivariantKPConv, KPConv, kernel_influence, kernel_point_disposition
from eon.nn.mlp import SharedMLP, batch_norm_channels
from eon.nn.pointnet2 import (
    EquivariantFeaturePropagation,
    EquivariantSetAbstraction,
    FeaturePropagation,
    SetAbstraction,
    sample_and_group,
)

__all__ = [
    "EquivariantFeaturePropagation",
    "EquivariantKPConv",
    "EquivariantSetAbstraction",
    "FeaturePropagation",
    "GroupConv",
    "GroupMixBlock",
    "KPConv",
    "KPConvBackbone",
    "Level",
    "PointNet2Backbone",
    "SetAbstraction",
    "SharedMLP",
    "batch_norm_channels",
    "count_parameters",
    "kernel_influence",
    "kernel_point_disposition",
    "sample_and_group",
]
