"""FullEON (paper Sec. 5.4, Table 6): equivariant through vote aggregation, decomposed only at the
proposal (scene-level equivariance over the whole feature extraction).

    seeds [B,S,C,G] -> EquivariantVoting -> EquivariantAggregation [B,R,C',G]
        -> RegionSuspension (h~, invariant region feature) -> Proposal -> Resumption

Votes: every branch predicts an offset in its own frame with the same MLP; the offsets are rotated
by g to the scene frame and averaged over the branches (an equivariant vector). Regions: member
offsets are rotated by g^-1 for branch g, a per-branch shared MLP, max over members, group mix.
At the proposal an orientation head scores every branch of the region feature; h~ is its arg-max
(uniform weights over exact ties, `orientation_weights`) and the invariant feature is f(h~).

Training: there are no seed heads; the region orientation is supervised by
`eon.models.votenet.ablations.losses.RegionOrientationLoss`, the symmetry-aware cross-entropy of EON's seed loss applied to regions
with the bin of their assigned gt box (positives: region centre within ``near_threshold`` of the
nearest gt centre, VoteNet's assignment).
"""

from __future__ import annotations

from typing import Literal

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor, nn

from eon.geometry.group import group_matrices
from eon.models.votenet.aggregation import check_sampling, group_regions
from eon.stages.suspension import orientation_weights
from eon.models.votenet.voting import VoteGenerator
from eon.geometry.group import rotate_by_matrices
from eon.nn.group_conv import GroupMixBlock
from eon.nn.mlp import SharedMLP
from eon.nn.pointnet2 import rotate_per_branch
from eon.ops import gather


class EquivariantVoting(TensorDictModuleBase):
    """Reads (seed, xyz) [B,S,3], (seed, features_eqv) [B,S,C,G].

    Writes (vote, xyz) [B,S,3], (vote, offset) [B,S,3] scene frame and (vote, features_eqv)
    [B,S,C,G] (seed feature + per-branch residual, L2-normalised per branch).
    """

    def __init__(self, channels: int, num_rotations: int):
        super().__init__()
        self.generator = VoteGenerator(channels)
        self.num_rotations = num_rotations
        self.register_buffer("rotations", group_matrices(num_rotations), persistent=False)
        self.in_keys = [("seed", "xyz"), ("seed", "features_eqv")]
        self.out_keys = [("vote", "xyz"), ("vote", "offset"), ("vote", "features_eqv")]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        per_branch = td["seed", "features_eqv"].transpose(-1, -2)  # [B,S,G,C]
        if per_branch.shape[-2] != self.num_rotations:
            raise ValueError(
                f"voting expects {self.num_rotations} group elements, seed features have {per_branch.shape[-2]}"
            )
        offset_branch, residual = self.generator(per_branch)  # [B,S,G,3] in branch g's frame
        offset = rotate_by_matrices(self.rotations.to(offset_branch.dtype), offset_branch).mean(dim=-2)
        features = per_branch + residual
        features = features / features.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        td.set(("vote", "xyz"), td["seed", "xyz"] + offset)
        td.set(("vote", "offset"), offset)
        td.set(("vote", "features_eqv"), features.transpose(-1, -2))
        return td


class EquivariantAggregation(TensorDictModuleBase):
    """Reads (vote, xyz), (vote, features_eqv) [B,S,C,G], (seed, xyz).

    Writes (region, xyz) [B,R,3], (region, features_eqv) [B,R,C',G], (region, members) [B,R,k],
    (region, member_count) [B,R]. Centres and members as `VoteAggregation` (`group_regions`).
    """

    def __init__(
        self,
        in_channels: int,
        num_proposals: int,
        num_rotations: int,
        radius: float = 0.3,
        num_samples: int = 16,
        mlp: tuple[int, ...] = (128, 128, 128),
        sampling: Literal["vote_fps", "seed_fps"] = "vote_fps",
    ):
        super().__init__()
        check_sampling(sampling)
        self.num_proposals = num_proposals
        self.num_rotations = num_rotations
        self.radius = radius
        self.num_samples = num_samples
        self.sampling = sampling
        self.mlp = SharedMLP((in_channels + 3, *mlp))
        self.mix = GroupMixBlock(mlp[-1], num_rotations)
        self.out_channels = mlp[-1]
        self.in_keys = [("vote", "xyz"), ("vote", "features_eqv"), ("seed", "xyz")]
        self.out_keys = [("region", k) for k in ("xyz", "features_eqv", "members", "member_count")]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        region_xyz, members, count, offsets = group_regions(
            td["vote", "xyz"], td["seed", "xyz"], self.num_proposals, self.radius, self.num_samples, self.sampling
        )
        grouped = torch.cat([
            rotate_per_branch(offsets, self.num_rotations),  # [B,R,G,k,3]: branch g sees g^-1 offsets
            gather(td["vote", "features_eqv"], members).movedim(-1, 2),  # [B,R,G,k,C]
        ], dim=-1)
        per_branch = self.mlp(grouped).amax(dim=-2)  # [B,R,G,C']
        td.set(("region", "xyz"), region_xyz)
        td.set(("region", "features_eqv"), self.mix(per_branch.movedim(2, -1)))
        td.set(("region", "members"), members)
        td.set(("region", "member_count"), count)
        return td


def tie_break_orientation(weights: Tensor, direction: Tensor) -> Tensor:
    """long [B,R]: the element with weight > 0 (the tied maxima) whose direction is closest to the
    equivariant vector ``direction`` [B,R,3] (largest dot product with (cos, sin) of its angle).

    A first-index arg-max over tied elements would not rotate with the scene; rotating the scene
    rotates ``direction`` and the tied set together, so this choice does.
    """
    rotations = group_matrices(weights.shape[-1], dtype=direction.dtype, device=direction.device)
    axes = rotations[:, :2, 0]  # [G,2] = (cos, sin) of each element, exact for multiples of 90 degrees
    score = (direction[..., None, :2] * axes).sum(dim=-1)  # [B,R,G]
    return score.masked_fill(weights <= 0, -torch.inf).argmax(dim=-1)


class RegionSuspension(TensorDictModuleBase):
    """Decomposition at the proposal. Reads (region, features_eqv) [B,R,C,G], (region, xyz),
    (region, members), (region, member_count), (seed, xyz).

    Writes (region, orientation_logits) [B,R,G], (region, orientation_weights) [B,R,G] (one-hot
    of h~, uniform over exact ties), (region, orientation) long [B,R] and (region, features)
    [B,R,C] = f(h~) (the average over exactly tied frames). Exact ties (e.g. a region whose
    feature is the same in every branch) take the tied frame nearest the direction from the
    region centre to its members' mean seed point (`tie_break_orientation`).
    """

    def __init__(self, channels: int, num_rotations: int, hidden: tuple[int, ...] = (64, 64, 64)):
        super().__init__()
        self.num_rotations = num_rotations
        self.head = nn.Sequential(SharedMLP((channels, *hidden)), nn.Linear(hidden[-1], 1))
        self.in_keys = [("region", "features_eqv"), ("region", "xyz"), ("region", "members"),
                        ("region", "member_count"), ("seed", "xyz")]
        self.out_keys = [("region", k) for k in ("orientation_logits", "orientation_weights", "orientation", "features")]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        features_eqv = td["region", "features_eqv"]
        if features_eqv.shape[-1] != self.num_rotations:
            raise ValueError(
                f"suspension expects {self.num_rotations} group elements, region features have {features_eqv.shape[-1]}"
            )
        logits = self.head(features_eqv.transpose(-1, -2)).squeeze(-1)
        weights = orientation_weights(logits.detach())
        members, count = td["region", "members"], td["region", "member_count"]
        valid = (torch.arange(members.shape[-1], device=members.device) < count.unsqueeze(-1)).unsqueeze(-1)
        offsets = gather(td["seed", "xyz"].detach(), members) - td["region", "xyz"].detach().unsqueeze(2)
        direction = (offsets * valid).sum(dim=2)  # [B,R,3], rotates with the scene
        td.set(("region", "orientation_logits"), logits)
        td.set(("region", "orientation_weights"), weights)
        td.set(("region", "orientation"), tie_break_orientation(weights, direction))
        td.set(("region", "features"), (features_eqv * weights.unsqueeze(-2)).sum(dim=-1))
        return td
