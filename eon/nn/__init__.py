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
    "KPConvBackbone",
    "Level",
    "PointNet2Backbone",
    "SetAbstraction",
    "count_parameters",
    "sample_and_group",
    "GroupConv",
    "GroupMixBlock",
    "KPConv",
    "SharedMLP",
    "batch_norm_channels",
    "kernel_influence",
    "kernel_point_disposition",
]
