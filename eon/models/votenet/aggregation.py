"""Vote aggregation: regions of votes summarised by a PointNet in the region frame.

Region centres are picked by FPS on the votes (``sampling="vote_fps"``, VoteNet's default) or on
the seeds (``"seed_fps"``); members are the votes within ``radius`` (ball query, reference
semantics). The region orientation h~ is the mode of the members' orientations g~ over the
foreground members (all members when none is foreground), ties broken in ways that rotate with
the scene (`region_orientation_mode`); member offsets are expressed in the region frame (rotated by h~^-1)
before the shared MLP and max-pool, so region features are invariant. With orientation 0
everywhere (VoteNet, ION) this is VoteNet's vote aggregation.
"""

from __future__ import annotations

from typing import Literal

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor

from eon.geometry.group import group_matrices, rotate_by_matrices
from eon.nn.mlp import SharedMLP
from eon.ops import ball_query, farthest_point_sample, gather
from eon.stages.orientation import region_orientation_mode


def check_sampling(sampling: str) -> None:
    """Raise ValueError unless ``sampling`` is "vote_fps" or "seed_fps"."""
    if sampling not in ("vote_fps", "seed_fps"):
        raise ValueError(f"sampling must be 'vote_fps' or 'seed_fps', got {sampling!r}")


def group_regions(
    vote_xyz: Tensor, seed_xyz: Tensor, num_proposals: int, radius: float, num_samples: int, sampling: str
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Region centres and members of vote aggregation, scene frame.

    vote_xyz, seed_xyz [B,S,3]. Centres are the votes picked by FPS on the votes ("vote_fps") or
    on the seeds ("seed_fps"); members are the votes within ``radius`` (ball query). Returns
    region_xyz [B,R,3], members long [B,R,k] vote indices, count long [B,R] and the member
    offsets from their centre divided by ``radius`` [B,R,k,3].
    """
    if vote_xyz.shape[1] < num_proposals:
        raise ValueError(f"{vote_xyz.shape[1]} votes are fewer than num_proposals={num_proposals}")
    sample_from = vote_xyz if sampling == "vote_fps" else seed_xyz
    region_xyz = gather(vote_xyz, farthest_point_sample(sample_from.detach(), num_proposals))
    members, count = ball_query(vote_xyz.detach(), region_xyz.detach(), radius, num_samples)
    offsets = (gather(vote_xyz, members) - region_xyz.unsqueeze(2)) / radius
    return region_xyz, members, count, offsets


class VoteAggregation(TensorDictModuleBase):
    """Reads (vote, xyz) [B,S,3], (vote, features) [B,S,C], (seed, xyz); with
    ``use_orientation`` also (seed, orientation_weights), (seed, orientation_logits) [B,S,G] and
    (seed, foreground_prob) [B,S].

    Writes (region, xyz) [B,R,3] scene frame, (region, orientation) long [B,R], (region, features)
    [B,R,C'] invariant, (region, members) long [B,R,k] vote indices, (region, member_count) [B,R].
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
        use_orientation: bool = True,
    ):
        super().__init__()
        check_sampling(sampling)
        self.num_proposals = num_proposals
        self.num_rotations = num_rotations
        self.radius = radius
        self.num_samples = num_samples
        self.sampling = sampling
        self.use_orientation = use_orientation
        self.mlp = SharedMLP((in_channels + 3, *mlp))
        self.out_channels = mlp[-1]
        self.register_buffer("rotations", group_matrices(num_rotations), persistent=False)
        self.in_keys = [("vote", "xyz"), ("vote", "features"), ("seed", "xyz")]
        if use_orientation:
            self.in_keys += [("seed", "orientation_weights"), ("seed", "orientation_logits"), ("seed", "foreground_prob")]
        self.out_keys = [
            ("region", "xyz"),
            ("region", "orientation"),
            ("region", "features"),
            ("region", "members"),
            ("region", "member_count"),
        ]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        region_xyz, members, count, offsets = group_regions(
            td["vote", "xyz"], td["seed", "xyz"], self.num_proposals, self.radius, self.num_samples, self.sampling
        )

        if self.use_orientation:
            valid = torch.arange(self.num_samples, device=members.device) < count.unsqueeze(-1)
            foreground = gather(td["seed", "foreground_prob"].detach(), members) > 0.5
            orientation = region_orientation_mode(
                gather(td["seed", "orientation_weights"], members), valid & foreground,
                gather(td["seed", "orientation_logits"].detach(), members),
                gather(td["seed", "xyz"].detach(), members) - region_xyz.detach().unsqueeze(2),
                region_xyz.detach() - td["seed", "xyz"].detach().mean(dim=1, keepdim=True),
            )
        else:
            orientation = torch.zeros(region_xyz.shape[:2], dtype=torch.long, device=region_xyz.device)

        inverse = self.rotations.to(offsets.dtype)[orientation].transpose(-1, -2)  # R(h~)^-1 [B,R,3,3]
        offsets = rotate_by_matrices(inverse.unsqueeze(2), offsets)
        grouped = torch.cat([offsets, gather(td["vote", "features"], members)], dim=-1)
        region_features = self.mlp(grouped).amax(dim=2)

        td.set(("region", "xyz"), region_xyz)
        td.set(("region", "orientation"), orientation)
        td.set(("region", "features"), region_features)
        td.set(("region", "members"), members)
        td.set(("region", "member_count"), count)
        return td
