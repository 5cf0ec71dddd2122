"""Group-Free-3D's losses (authors' code, zeliu98/Group-Free-3D models/loss_helper.py), weights as
the authors'.

- KPS: sigmoid focal loss (alpha 0.25, gamma 2) on every seed's sampling logit, averaged over the
  seeds; positives are, for every object, the ``num_positives`` (4) of its seeds closest to its
  centre, distance measured in the box frame and divided by the box size (the authors divide
  axis-aligned offsets by the size: the same for their axis-aligned boxes, and invariant for
  oriented ones).
- Every stage (proposal head and each decoder layer): a query's target is the object its seed
  lies on (no matching); positive when there is one. Objectness focal loss (over all queries,
  summed, divided by the positives; the 2-logit head's sigmoid(l1 - l0) is its softmax), centre
  smooth-L1 (delta 0.04, in the query frame so the loss is rotation invariant for any N), and
  VoteNet's heading / size / semantic terms (`heading_size_semantic_terms`: heading bin CE x0.1 +
  residual smooth-L1, size cluster CE x0.1 + residual smooth-L1 with delta 1/9, semantic CE),
  averaged over the positives. Headings are targets in each query's frame
  (gt yaw minus the query orientation), as for VoteNet.
- ("loss", "detection") = kps_weight * kps + the mean over the L + 1 stages; `DetectionLoss`
  adds EON's seed terms and the x10 scale.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor

from eon.geometry.box_coder import BoxCoder
from eon.geometry.group import TWO_PI, group_matrices, rotate_points_yaw
from eon.stages.losses import HEAD_TERMS_KEYS, _masked_mean, heading_size_semantic_terms
from eon.stages.losses import sigmoid_focal_loss
from eon.models.group_free.decoder import stage_keys
from eon.nn.transformer import in_frame
from eon.ops import gather

STAGE_TERMS = ("objectness", "center", "heading_class", "heading_residual", "size_class", "size_residual", "semantic")


def seed_instances(td: TensorDictBase) -> Tensor:
    """long [B,S]: the gt index of the object each seed lies on, -1 for background."""
    return torch.gather(td["instance"], 1, td["seed", "index"])


def kps_positives(seed_xyz: Tensor, instance: Tensor, gt_boxes: Tensor, num_positives: int = 4) -> Tensor:
    """bool [B,S]: for every object its ``num_positives`` seeds (fewer if it has fewer) closest to
    the box centre, offsets in the box frame divided by the box size.

    seed_xyz [B,S,3], instance long [B,S] (-1 background), gt_boxes [B,M,7]."""
    batch, num_seeds = instance.shape
    if gt_boxes.shape[1] == 0:
        return torch.zeros_like(instance, dtype=torch.bool)
    box = gather(gt_boxes, instance.clamp_min(0))  # [B,S,7]
    local = rotate_points_yaw(seed_xyz - box[..., :3], -box[..., 6]) / box[..., 3:6].clamp_min(1e-6)
    distance = local.pow(2).sum(dim=-1)
    objects = torch.arange(gt_boxes.shape[1], device=instance.device)
    on_object = instance.unsqueeze(-1) == objects  # [B,S,M]
    per_object = torch.where(on_object, distance.unsqueeze(-1), math.inf)
    k = min(num_positives, num_seeds)
    nearest = torch.argsort(per_object, dim=1, stable=True)[:, :k]  # [B,k,M]
    chosen = torch.gather(on_object, 1, nearest)  # an object with fewer seeds has fewer positives
    positive = torch.zeros(batch, num_seeds, dtype=torch.bool, device=instance.device)
    rows = torch.arange(batch, device=instance.device)[:, None, None].expand_as(nearest)
    positive[rows[chosen], nearest[chosen]] = True
    return positive


class GroupFreeLoss(TensorDictModuleBase):
    """Writes ("loss", "kps"), ("loss", f"stage{l}") for every stage, the last stage's terms
    ("loss", name) for name in `STAGE_TERMS`, and ("loss", "detection")."""

    def __init__(self, box_coder: BoxCoder, num_rotations: int, num_stages: int, kps_weight: float = 0.8,
                 num_positives: int = 4, objectness_weight: float = 0.1, semantic_weight: float = 0.1,
                 center_delta: float = 0.04, size_delta: float = 1.0 / 9.0, focal_alpha: float = 0.25,
                 focal_gamma: float = 2.0):
        super().__init__()
        self.box_coder = box_coder
        self.num_rotations = num_rotations
        self.num_stages = num_stages
        self.kps_weight, self.num_positives = kps_weight, num_positives
        self.objectness_weight, self.semantic_weight = objectness_weight, semantic_weight
        self.center_delta, self.size_delta = center_delta, size_delta
        self.focal_alpha, self.focal_gamma = focal_alpha, focal_gamma
        self.register_buffer("rotations", group_matrices(num_rotations), persistent=False)
        self.in_keys = [("seed", "xyz"), ("seed", "index"), ("seed", "sampling_logits"), ("query", "index"),
                        ("query", "orientation"), "instance", ("gt", "boxes"), ("gt", "labels"), ("gt", "mask")]
        self.in_keys += [key for stage in range(num_stages) for key in stage_keys(stage)]
        names = ["kps"] + [f"stage{s}" for s in range(num_stages)] + list(STAGE_TERMS) + ["detection"]
        self.out_keys = [("loss", n) for n in names]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        instance = seed_instances(td)
        positive_seeds = kps_positives(td["seed", "xyz"], instance, td["gt", "boxes"], self.num_positives)
        kps = sigmoid_focal_loss(td["seed", "sampling_logits"], positive_seeds.float(), self.focal_alpha, self.focal_gamma)
        losses = {"kps": kps.mean()}
        query_instance = torch.gather(instance, 1, td["query", "index"])
        stages = []
        for stage in range(self.num_stages):
            terms = self.stage_terms(td, f"stage{stage}", query_instance)
            box = (terms["center"] + 0.1 * terms["heading_class"] + terms["heading_residual"]
                   + 0.1 * terms["size_class"] + terms["size_residual"])
            losses[f"stage{stage}"] = self.objectness_weight * terms["objectness"] + box + self.semantic_weight * terms["semantic"]
            stages.append(losses[f"stage{stage}"])
        losses.update(terms)  # the last stage's terms, for the logs
        losses["detection"] = self.kps_weight * losses["kps"] + torch.stack(stages).mean()
        return TensorDict({"loss": losses}, batch_size=[])

    def stage_terms(self, td: TensorDictBase, stage: str, query_instance: Tensor) -> dict[str, Tensor]:
        """The terms of one stage's predictions; query_instance long [B,K] (-1: negative)."""
        positive = query_instance >= 0
        gt_boxes = td["gt", "boxes"]
        if gt_boxes.shape[1] == 0:
            gt_boxes = gt_boxes.new_zeros(gt_boxes.shape[0], 1, 7)
            gt_labels = torch.zeros(gt_boxes.shape[0], 1, dtype=torch.long, device=gt_boxes.device)
        else:
            gt_labels = td["gt", "labels"]
        target = gather(gt_boxes, query_instance.clamp_min(0))  # [B,K,7]
        label = torch.gather(gt_labels, 1, query_instance.clamp_min(0))
        out = {}

        logits = td[stage, "objectness_logits"]
        focal = sigmoid_focal_loss(logits[..., 1] - logits[..., 0], positive.float(), self.focal_alpha, self.focal_gamma)
        out["objectness"] = focal.sum() / positive.sum().clamp_min(1)

        orientation = td["query", "orientation"]
        rotation = self.rotations.to(target.dtype)[orientation]
        error = in_frame(rotation, (td[stage, "center"] - target[..., :3]).unsqueeze(2)).squeeze(2)
        centre = F.smooth_l1_loss(error, torch.zeros_like(error), beta=self.center_delta, reduction="none").sum(-1)
        out["center"] = _masked_mean(centre, positive)

        angle = orientation.to(target.dtype) * (TWO_PI / self.num_rotations)
        head = {k: td[stage, k] for k in HEAD_TERMS_KEYS}
        out.update(heading_size_semantic_terms(self.box_coder, head, target, label, angle, positive, self.size_delta))
        return out
