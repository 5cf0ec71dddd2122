"""Mixing of the branches of an equivariant feature: circular convolution over C_N.

An equivariant feature has layout [..., C, G] with the group axis last (element k = rotation by
2*pi*k/G about +z). A circular convolution over that axis commutes with ``torch.roll`` along it,
so it preserves equivariance exactly (EPN's "orientation channel communication").
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from eon.nn.mlp import batch_norm_channels


class GroupConv(nn.Module):
    """Circular 1-D convolution (kernel 3) over the group axis, mixing channels.

    forward: [..., channels_in, G] -> [..., channels_out, G], with G == num_rotations.
    """

    def __init__(self, channels_in: int, channels_out: int, num_rotations: int, bias: bool = True):
        super().__init__()
        if num_rotations < 1:
            raise ValueError(f"num_rotations must be >= 1, got {num_rotations}")
        self.num_rotations = num_rotations
        self.conv = nn.Conv1d(channels_in, channels_out, kernel_size=3, padding=1, padding_mode="circular", bias=bias)

    def forward(self, x: Tensor) -> Tensor:
        if x.shape[-1] != self.num_rotations or x.shape[-2] != self.conv.in_channels:
            raise ValueError(
                f"GroupConv expects [..., {self.conv.in_channels}, {self.num_rotations}], got {list(x.shape)}"
            )
        # One matmul per group element g over the rows [x_{g-1}, x_g, x_{g+1}]: the circular
        # Conv1d's arithmetic with its weights, faster on CPU than a convolution over a length-G
        # signal. A roll of the group axis only reorders these identical calls, so it stays exact.
        # (Measured not exact under a roll: the rows of one large matmul, torch.bmm's batch entries,
        # and a transposed weight operand: their sum order depends on where the data lies.)
        lead, channels = x.shape[:-2], x.shape[-2]
        rows = x.reshape(-1, channels, self.num_rotations).movedim(-1, 0)  # [G, N, C_in]
        stacked = torch.cat([rows.roll(1, dims=0), rows, rows.roll(-1, dims=0)], dim=-1)  # [G, N, 3*C_in]
        weight = self.conv.weight.permute(2, 1, 0).reshape(-1, self.conv.out_channels).contiguous()  # [3*C_in, C_out]
        # stored [N, G, C_out] (a channels-last view is returned): the batch norm that follows
        # reads it without a copy
        out = torch.stack([stacked[g] @ weight for g in range(self.num_rotations)], dim=-2)
        if self.conv.bias is not None:
            out = out + self.conv.bias
        return out.reshape(*lead, self.num_rotations, self.conv.out_channels).movedim(-1, -2)


class GroupMixBlock(nn.Module):
    """GroupConv (no bias) -> BatchNorm over channels -> activation; identity when num_rotations == 1.

    BatchNorm statistics are shared over points and group elements, so a roll of the group axis
    commutes with the block in train and eval mode. With one rotation there is nothing to mix and
    the block has no parameters, so an N=1 network is exactly the plain network.

    forward: [..., channels, G] -> [..., channels, G].
    """

    def __init__(self, channels: int, num_rotations: int, activation: nn.Module | None = None):
        super().__init__()
        self.num_rotations = num_rotations
        if num_rotations == 1:
            self.conv, self.norm, self.activation = None, None, None
            return
        self.conv = GroupConv(channels, channels, num_rotations, bias=False)
        self.norm = nn.BatchNorm1d(channels)
        self.activation = nn.ReLU() if activation is None else activation

    def forward(self, x: Tensor) -> Tensor:
        if x.shape[-1] != self.num_rotations:
            raise ValueError(f"GroupMixBlock expects a group axis of size {self.num_rotations}, got {list(x.shape)}")
        if self.conv is None:
            return x
        return self.activation(batch_norm_channels(self.norm, self.conv(x), channel_dim=-2))
