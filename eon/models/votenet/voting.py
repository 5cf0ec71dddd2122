"""Voting in the object frame (VoteNet's Hough voting, made equivariant).

Each seed predicts, from its invariant object-frame feature, an offset to its object's centre in
its own frame g~ and a feature residual. The offset is rotated back to the scene frame by g~ for
every seed (foreground or not), so rotating the scene by g_m rotates every vote by g_m exactly.
With orientation 0 everywhere (VoteNet, ION) this is VoteNet's voting module unchanged.
"""

from __future__ import annotations

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor, nn

from eon.geometry.group import group_matrices, rotate_by_matrices
from eon.nn.mlp import SharedMLP


class VoteGenerator(nn.Module):
    """features [B,S,C] -> (offset [B,S,3] in the seed's frame, feature residual [B,S,C])."""

    def __init__(self, channels: int):
        super().__init__()
        self.mlp = nn.Sequential(SharedMLP((channels, channels, channels)), nn.Linear(channels, 3 + channels))

    def forward(self, features: Tensor) -> tuple[Tensor, Tensor]:
        out = self.mlp(features)
        return out[..., :3], out[..., 3:]


class Voting(TensorDictModuleBase):
    """Reads (seed, xyz) [B,S,3], (seed, features) [B,S,C], (seed, orientation_weights) [B,S,G]
    (one-hot of g~; uniform over exact ties, whose offsets are averaged).

    Writes (vote, xyz) [B,S,3] scene frame and (vote, features) [B,S,C] (L2-normalised, as
    VoteNet does before aggregation), (vote, offset) [B,S,3] scene-frame offsets.
    """

    def __init__(self, channels: int, num_rotations: int):
        super().__init__()
        self.generator = VoteGenerator(channels)
        self.num_rotations = num_rotations
        self.register_buffer("rotations", group_matrices(num_rotations), persistent=False)
        self.in_keys = [("seed", "xyz"), ("seed", "features"), ("seed", "orientation_weights")]
        self.out_keys = [("vote", "xyz"), ("vote", "features"), ("vote", "offset")]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        features = td["seed", "features"]
        offset_object, residual = self.generator(features)
        weights = td["seed", "orientation_weights"].to(offset_object.dtype)  # [B,S,G]
        rotated = rotate_by_matrices(self.rotations.to(offset_object.dtype), offset_object.unsqueeze(-2))  # [B,S,G,3]
        offset = (weights.unsqueeze(-1) * rotated).sum(dim=-2)
        vote_features = features + residual
        vote_features = vote_features / vote_features.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        td.set(("vote", "xyz"), td["seed", "xyz"] + offset)
        td.set(("vote", "features"), vote_features)
        td.set(("vote", "offset"), offset)
        return td


