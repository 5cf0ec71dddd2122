"""VoteNet + NOCS (the supplement's baseline): category-level pose estimation refines the heading.

For every region member (the seed point that cast the vote) a head predicts its normalized object
coordinates (NOCS, Wang et al. 2019): the point in its object's box frame divided by the box
size, in [-0.5, 0.5]^3, from the region feature and the member's offset to the region centre. At
inference the yaw is the closed-form 2-D Procrustes fit (rotation only, after centring) of the
predicted NOCS scaled by the predicted size onto the members' actual offsets in the xy plane, and
it replaces the box heading. Not equivariant: the head sees scene-frame offsets.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor, nn

from eon.geometry.group import wrap_angle
from eon.nn.mlp import SharedMLP
from eon.ops import gather


def procrustes_yaw(source: Tensor, target: Tensor, weight: Tensor) -> tuple[Tensor, Tensor]:
    """The yaw theta minimising sum_n w_n |R(theta) (s_n - s_mean) - (t_n - t_mean)|^2 in xy.

    source / target [...,n,2 or 3] (only x, y are used), weight [...,n] >= 0 (weighted means).
    Returns (yaw [...] in [-pi, pi), strength [...]: the norm of the cross-covariance terms; 0
    when the fit is undetermined, e.g. fewer than two distinct points).
    """
    w = weight.to(source.dtype).unsqueeze(-1)
    total = w.sum(dim=-2, keepdim=True).clamp_min(1e-12)
    s = source[..., :2] - (w * source[..., :2]).sum(dim=-2, keepdim=True) / total
    t = target[..., :2] - (w * target[..., :2]).sum(dim=-2, keepdim=True) / total
    w = w.squeeze(-1)
    cos_term = (w * (s[..., 0] * t[..., 0] + s[..., 1] * t[..., 1])).sum(dim=-1)
    sin_term = (w * (s[..., 0] * t[..., 1] - s[..., 1] * t[..., 0])).sum(dim=-1)
    return wrap_angle(torch.atan2(sin_term, cos_term)), torch.hypot(sin_term, cos_term)


def member_offsets(td: TensorDictBase) -> tuple[Tensor, Tensor]:
    """(members' seed points [B,R,k,3], offsets to the region centre [B,R,k,3])."""
    member_xyz = gather(td["seed", "xyz"], td["region", "members"])
    return member_xyz, member_xyz - td["region", "xyz"].unsqueeze(2)


def valid_members(td: TensorDictBase) -> Tensor:
    count = td["region", "member_count"]
    return torch.arange(td["region", "members"].shape[-1], device=count.device) < count.unsqueeze(-1)


class NocsHead(TensorDictModuleBase):
    """Reads (region, features) [B,R,C], (region, xyz), (region, members) [B,R,k], (region,
    member_count), (seed, xyz), (proposal, boxes) [B,R,7].

    Writes (proposal, nocs) [B,R,k,3], (proposal, nocs_yaw) [B,R] (the Procrustes yaw),
    (proposal, box_yaw) [B,R] (the heading head's yaw, kept for reference) and (proposal, boxes)
    with the yaw replaced where the fit is determined (at least two distinct valid members).
    """

    def __init__(self, in_channels: int, hidden: int = 128, min_strength: float = 1e-6):
        super().__init__()
        self.mlp = nn.Sequential(SharedMLP((in_channels + 3, hidden, hidden)), nn.Linear(hidden, 3))
        self.min_strength = min_strength
        self.in_keys = [("region", "features"), ("region", "xyz"), ("region", "members"), ("region", "member_count"),
                        ("seed", "xyz"), ("proposal", "boxes")]
        self.out_keys = [("proposal", "nocs"), ("proposal", "nocs_yaw"), ("proposal", "box_yaw"), ("proposal", "boxes")]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        _, offsets = member_offsets(td)
        features = td["region", "features"]
        expanded = features.unsqueeze(2).expand(-1, -1, offsets.shape[2], -1)
        nocs = self.mlp(torch.cat([expanded, offsets], dim=-1))  # [B,R,k,3]

        boxes = td["proposal", "boxes"]
        object_frame = nocs.detach() * boxes[..., None, 3:6].detach()
        yaw, strength = procrustes_yaw(object_frame, offsets.detach(), valid_members(td))
        determined = strength > self.min_strength
        refined = torch.cat([boxes[..., :6], torch.where(determined, yaw, boxes[..., 6]).unsqueeze(-1)], dim=-1)
        td.set(("proposal", "nocs"), nocs)
        td.set(("proposal", "nocs_yaw"), yaw)
        td.set(("proposal", "box_yaw"), boxes[..., 6])
        td.set(("proposal", "boxes"), refined)
        return td
