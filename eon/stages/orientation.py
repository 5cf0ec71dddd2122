"""The orientation of a group of seeds (a VoteNet region, a Group-Free query's neighbourhood): the
mode of its members' orientation hypotheses g~, with tie breaks that rotate with the scene."""

from __future__ import annotations

import torch
from torch import Tensor

from eon.geometry.group import group_matrices


def region_orientation_mode(
    member_votes: Tensor, member_weight: Tensor, member_logits: Tensor, member_offsets: Tensor | None = None,
    region_offsets: Tensor | None = None,
) -> Tensor:
    """Mode orientation of each region.

    member_votes [B,R,k,G]: each member's orientation as a one-hot of its g~ (uniform over exact
    ties, `eon.stages.suspension.orientation_weights`); member_weight bool [B,R,k]: members that
    vote (valid foreground members); member_logits [B,R,k,G]: the members' orientation logits.
    Returns long [B,R]: the bin with the most votes, ties broken by the larger summed member
    log-probability (the summed logits, which rank the bins the same way; summed in float64 from
    exactly rolled logits, so the sums rotate with the scene bit for bit and exact ties are rare; a
    first-index tie break would not rotate with the scene). Members whose logits are rotations of
    each other (a symmetric object) still tie exactly: then ``member_offsets`` [B,R,k,3] (the
    members' seeds from the region centre, scene frame) decide, by the larger sum of the
    offsets' x in the bin's frame (where the members lie ahead), which rotates with the scene
    too. A region that is itself symmetric (say one member with a 2-fold symmetric neighbourhood
    and no offset) has nothing inside it to tell its tied bins apart: ``region_offsets`` [B,R,3]
    (the region centre from the scene's seed centroid, scene frame) decide next the same way, by
    where the region lies ahead of the scene's centre. Bins still exactly tied give the first bin
    of their cyclic run (the tied bin whose predecessor is not tied); only several separate runs,
    or all G bins, fall back to the lowest index. Regions without any voting member take the mode
    over all their members.
    """
    empty = ~member_weight.any(dim=-1, keepdim=True)
    weight = (member_weight | empty).to(torch.float64).unsqueeze(-1)  # [B,R,k,1]
    counts = (member_votes.to(torch.float64) * weight).sum(dim=-2)  # [B,R,G]
    score = (member_logits.to(torch.float64) * weight).sum(dim=-2)  # [B,R,G]
    is_mode = counts == counts.amax(dim=-1, keepdim=True)
    best = score.masked_fill(~is_mode, -torch.inf)
    tied = best == best.amax(dim=-1, keepdim=True)
    rotations = group_matrices(member_votes.shape[-1], torch.float64, member_votes.device)  # [G,3,3]
    directions = []
    if member_offsets is not None:
        directions.append((member_offsets.to(torch.float64) * weight).sum(dim=-2))  # [B,R,3], summed over members
    if region_offsets is not None:
        directions.append(region_offsets.to(torch.float64))
    for d in directions:
        # x of R(g)^-1 d = R(g)[0,0] dx + R(g)[1,0] dy: [B,R,G]
        ahead = d[..., 0:1] * rotations[:, 0, 0] + d[..., 1:2] * rotations[:, 1, 0]
        ahead = ahead.masked_fill(~tied, -torch.inf)
        tied = ahead == ahead.amax(dim=-1, keepdim=True)
    run_start = tied & ~tied.roll(1, dims=-1)
    choice = torch.where(run_start.any(dim=-1, keepdim=True), run_start, tied)
    return choice.to(torch.uint8).argmax(dim=-1)  # the first True
