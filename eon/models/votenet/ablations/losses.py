"""Losses of the ablation detectors: FullEON's region orientation and VoteNet+NOCS's coordinates.

Both use VoteNet's proposal assignment (`eon.stages.losses.assign_regions`) and return a new
TensorDict (batch size []) with their scalar under ("loss", name), like every loss module here.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor

from eon.data.labels import equivalent_bins
from eon.geometry.boxes import points_to_box_frame
from eon.stages.losses import assign_regions
from eon.models.votenet.ablations.nocs import member_offsets, valid_members
from eon.ops import gather


class RegionOrientationLoss(TensorDictModuleBase):
    """("loss", "region_orientation"): symmetry-aware orientation CE of positive regions (minimum
    over the bins equivalent under the assigned object's symmetry)."""

    def __init__(self, num_rotations: int, near_threshold: float = 0.3):
        super().__init__()
        self.num_rotations = num_rotations
        self.near_threshold = near_threshold
        self.in_keys = [("region", "xyz"), ("region", "orientation_logits"),
                        ("gt", "boxes"), ("gt", "symmetry"), ("gt", "mask")]
        self.out_keys = [("loss", "region_orientation")]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        logits = td["region", "orientation_logits"]
        gt_boxes = td["gt", "boxes"]
        assignment, positive, _ = assign_regions(td["region", "xyz"], gt_boxes, td["gt", "mask"], self.near_threshold)
        if gt_boxes.shape[1] == 0:
            loss = logits.sum() * 0.0
        else:
            yaw = torch.gather(gt_boxes[..., 6], 1, assignment)
            symmetry = torch.gather(td["gt", "symmetry"], 1, assignment)
            allowed = equivalent_bins(yaw, symmetry, self.num_rotations)
            best = torch.log_softmax(logits.float(), dim=-1).masked_fill(~allowed, -math.inf).amax(dim=-1)
            best = torch.where(positive, best, torch.zeros_like(best))
            loss = -best.sum() / (positive.sum() + 1e-6)
        return TensorDict({"loss": {"region_orientation": loss}}, batch_size=[])


def nocs_targets(td: TensorDictBase, near_threshold: float) -> tuple[Tensor, Tensor]:
    """(NOCS targets [B,R,k,3], mask bool [B,R,k]): each member's coordinates in the box frame of
    its region's assigned gt object divided by the box size; the mask keeps valid members of
    positive regions that lie on that object (``instance`` of their seed point)."""
    gt_boxes = td["gt", "boxes"]
    assignment, positive, _ = assign_regions(td["region", "xyz"], gt_boxes, td["gt", "mask"], near_threshold)
    member_xyz, _ = member_offsets(td)
    batch, regions, k, _ = member_xyz.shape
    if gt_boxes.shape[1] == 0:
        return torch.zeros_like(member_xyz), torch.zeros((batch, regions, k), dtype=torch.bool, device=member_xyz.device)
    seed_instance = torch.gather(td["instance"], 1, td["seed", "index"])  # [B,S]
    on_object = gather(seed_instance, td["region", "members"]) == assignment.unsqueeze(-1)
    mask = valid_members(td) & positive.unsqueeze(-1) & on_object
    assigned = torch.gather(gt_boxes, 1, assignment.unsqueeze(-1).expand(-1, -1, 7))  # [B,R,7]
    local = points_to_box_frame(member_xyz.reshape(batch * regions, k, 3), assigned.reshape(batch * regions, 1, 7))
    targets = local.reshape(batch, regions, k, 3) / assigned[..., None, 3:6]
    return targets, mask


class NocsLoss(TensorDictModuleBase):
    """("loss", "nocs"): L1 between predicted and target NOCS (summed over xyz), mean over the
    members of positive regions that lie on the assigned object."""

    def __init__(self, near_threshold: float = 0.3):
        super().__init__()
        self.near_threshold = near_threshold
        self.in_keys = [("region", "xyz"), ("region", "members"), ("region", "member_count"), ("seed", "xyz"),
                        ("seed", "index"), "instance", ("gt", "boxes"), ("gt", "mask"), ("proposal", "nocs")]
        self.out_keys = [("loss", "nocs")]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        targets, mask = nocs_targets(td, self.near_threshold)
        error = (td["proposal", "nocs"] - targets).abs().sum(dim=-1)
        loss = (error * mask).sum() / (mask.sum() + 1e-6)
        return TensorDict({"loss": {"nocs": loss}}, batch_size=[])
