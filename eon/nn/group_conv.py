"""Mixing of the branches of an equivariant feature: circular convolution over C_N.

An equivariant feature has layout [..., C, G] with the group axis last (element k = rotation by
2*pi*k/G about +z). A circular convolution over that axis commutes with ``torch.roll`` along it,
so it preserves equivariance exactly (EPN's "orientation channel communication").
"""

from __future__ import annotations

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
        lead = x.shape[:-2]
        out = self.conv(x.reshape(-1, x.shape[-2], x.shape[-1]))
        return out.reshape(*lead, out.shape[-2], out.shape[-1])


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
