"""Neural layers and backbones, plain and C_N-equivariant (tensor in, tensor out).

Plain features are [B,S,C]; equivariant features are [B,S,C,G] with the group axis last.
"""

from eon.nn.group_conv import GroupConv, GroupMixBlock
from eon.nn.kpconv import EquivariantKPConv, KPConv, kernel_influence, kernel_point_disposition
from eon.nn.mlp import SharedMLP, batch_norm_channels

__all__ = [
    "EquivariantKPConv",
    "GroupConv",
    "GroupMixBlock",
    "KPConv",
    "SharedMLP",
    "batch_norm_channels",
    "kernel_influence",
    "kernel_point_disposition",
]
