"""VoteNet's losses and EON's seed losses, with the authors' weights as defaults.

VoteNet (Qi et al. 2019, its released code): vote L1 loss on foreground seeds; objectness
cross-entropy (regions whose centre lies within 0.3 m of a gt centre are positive, beyond 0.6 m
negative, in between ignored; class weights 0.2/0.8); box loss = centre (chamfer between
predicted and gt centres) + 0.1 heading-bin CE + heading residual Huber + 0.1 size-cluster CE +
size residual Huber; 0.1 semantic CE. Proposals are assigned to the nearest gt centre.
EON adds, on the seeds: foreground cross-entropy (weights 0.25 bg / 1.0 fg) and the
symmetry-aware orientation cross-entropy (minimum over the bins equivalent under the object's
symmetry), each weighted 0.1.

Every loss module reads a batch TensorDict [B] and returns a new TensorDict (batch size [])
holding its scalars under ("loss", name), as torchrl's loss modules do (a [B] TensorDict cannot
hold scalars). Heading targets are expressed in each region's frame h~ (the frame
the proposal head predicts in), so the same loss trains VoteNet (h~ = 0) and EON.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor

from eon.geometry.box_coder import BoxCoder
from eon.geometry.group import TWO_PI, wrap_angle
from eon.stages.suspension import seed_labels


def assign_regions(
    region_xyz: Tensor, gt_boxes: Tensor, gt_mask: Tensor, near_threshold: float
) -> tuple[Tensor, Tensor, Tensor]:
    """VoteNet's proposal assignment: (index long [B,R] of the nearest valid gt centre, positive
    bool [B,R]: that centre is closer than ``near_threshold``, the distance [B,R] to it)."""
    if gt_boxes.shape[1] == 0:
        zeros = torch.zeros(region_xyz.shape[:2], dtype=torch.long, device=region_xyz.device)
        return zeros, zeros.bool(), torch.full(region_xyz.shape[:2], math.inf, device=region_xyz.device)
    far = torch.where(gt_mask, 0.0, 1e6).unsqueeze(1)  # padded gt pushed far away
    nearest, assignment = (torch.cdist(region_xyz, gt_boxes[..., :3]) + far).min(dim=-1)
    return assignment, nearest < near_threshold, nearest


def _masked_mean(values: Tensor, mask: Tensor) -> Tensor:
    mask = mask.to(values.dtype)
    return (values * mask).sum() / (mask.sum() + 1e-6)


def _huber(x: Tensor, delta: float = 1.0) -> Tensor:
    return F.huber_loss(x, torch.zeros_like(x), reduction="none", delta=delta)


HEAD_TERMS_KEYS = ("heading_logits", "heading_residuals", "size_logits", "size_residuals", "class_logits")


def heading_size_semantic_terms(box_coder: BoxCoder, head: dict[str, Tensor], target: Tensor, label: Tensor,
                                frame_angle: Tensor, positive: Tensor, size_delta: float = 1.0) -> dict[str, Tensor]:
    """VoteNet's heading, size and semantic terms, averaged over ``positive`` [B,R].

    head: the `ProposalHead` outputs named in ``HEAD_TERMS_KEYS`` (frame-local); target [B,R,7]
    the assigned gt boxes, label long [B,R] their classes (= size clusters); frame_angle [B,R] the
    angle of the frame the head predicts in (the heading target is gt yaw minus it). Heading bin
    CE, heading residual Huber (delta 1), size cluster CE, size residual smooth-L1 (``size_delta``;
    1 is VoteNet's Huber) averaged over x/y/z, semantic CE. Returns heading_class,
    heading_residual, size_class, size_residual, semantic.
    """
    terms = {}
    heading_bin, heading_res = box_coder.encode_heading(wrap_angle(target[..., 6] - frame_angle))
    heading_ce = F.cross_entropy(head["heading_logits"].transpose(1, 2), heading_bin, reduction="none")
    terms["heading_class"] = _masked_mean(heading_ce, positive)
    predicted_res = torch.gather(head["heading_residuals"], -1, heading_bin.unsqueeze(-1)).squeeze(-1)
    terms["heading_residual"] = _masked_mean(_huber(predicted_res - heading_res), positive)

    # size: cluster = semantic class, residual normalised by the cluster's mean size
    size_ce = F.cross_entropy(head["size_logits"].transpose(1, 2), label, reduction="none")
    terms["size_class"] = _masked_mean(size_ce, positive)
    size_target = box_coder.encode_size(target[..., 3:6], label)
    predicted_size = torch.gather(
        head["size_residuals"], -2, label[..., None, None].expand(*label.shape, 1, 3)
    ).squeeze(-2)
    # smooth-L1 with beta d == Huber with delta d, divided by d
    size_error = _huber(predicted_size - size_target, size_delta)
    if size_delta != 1.0:
        size_error = size_error / size_delta
    terms["size_residual"] = _masked_mean(size_error.mean(dim=-1), positive)

    semantic = F.cross_entropy(head["class_logits"].transpose(1, 2), label, reduction="none")
    terms["semantic"] = _masked_mean(semantic, positive)
    return terms


def sigmoid_focal_loss(logits: Tensor, target: Tensor, alpha: float = 0.25, gamma: float = 2.0) -> Tensor:
    """Elementwise focal loss (Lin et al. 2017) of logits against a {0,1} target, same shape."""
    prob = torch.sigmoid(logits)
    ce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    p_t = prob * target + (1 - prob) * (1 - target)
    alpha_t = alpha * target + (1 - alpha) * (1 - target)
    return alpha_t * (1 - p_t).pow(gamma) * ce


class VoteNetLoss(TensorDictModuleBase):
    """VoteNet's vote, objectness, box and semantic losses. Writes ("loss", name) for
    vote, objectness, center, heading_class, heading_residual, size_class, size_residual,
    semantic, and ("loss", "detection") = their weighted sum."""

    def __init__(
        self,
        box_coder: BoxCoder,
        num_rotations: int,
        near_threshold: float = 0.3,
        far_threshold: float = 0.6,
        objectness_weights: tuple[float, float] = (0.2, 0.8),
        objectness_weight: float = 0.5,
        semantic_weight: float = 0.1,
    ):
        super().__init__()
        self.box_coder = box_coder
        self.num_rotations = num_rotations
        self.near_threshold = near_threshold
        self.far_threshold = far_threshold
        self.register_buffer("objectness_class_weights", torch.tensor(objectness_weights), persistent=False)
        self.objectness_weight = objectness_weight
        self.semantic_weight = semantic_weight
        self.in_keys = [
            ("seed", "xyz"), ("seed", "index"), ("vote", "xyz"), ("region", "xyz"), ("region", "orientation"),
            "points", "instance", ("gt", "boxes"), ("gt", "labels"), ("gt", "symmetry"), ("gt", "mask"),
        ] + [("proposal", k) for k in ("objectness_logits", "center", "heading_logits", "heading_residuals",
                                        "size_logits", "size_residuals", "class_logits")]
        self.names = ["vote", "objectness", "center", "heading_class", "heading_residual", "size_class", "size_residual", "semantic"]
        self.out_keys = [("loss", n) for n in self.names] + [("loss", "detection")]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        gt_boxes, gt_labels, gt_mask = td["gt", "boxes"], td["gt", "labels"], td["gt", "mask"]
        losses = {}

        # votes: L1 distance to the seed's object centre, foreground seeds only
        seeds = seed_labels(td, self.num_rotations)
        vote_target = td["seed", "xyz"] + seeds["vote_target"]
        vote_error = (td["vote", "xyz"] - vote_target).abs().sum(dim=-1)
        losses["vote"] = _masked_mean(vote_error, seeds["foreground"])

        # proposal -> nearest gt centre (padded gt pushed far away)
        region_xyz = td["region", "xyz"]
        gt_centre = gt_boxes[..., :3]
        far = torch.where(gt_mask, 0.0, 1e6).unsqueeze(1)  # [B,1,K] padded gt pushed far away
        assignment, positive, nearest = assign_regions(region_xyz, gt_boxes, gt_mask, self.near_threshold)
        counted = positive | (nearest > self.far_threshold)
        objectness = F.cross_entropy(
            td["proposal", "objectness_logits"].transpose(1, 2), positive.long(),
            weight=self.objectness_class_weights, reduction="none",
        )
        losses["objectness"] = _masked_mean(objectness, counted)

        # centre: chamfer between predicted centres (positives) and valid gt centres
        centre = td["proposal", "center"]
        sq = torch.cdist(centre, gt_centre).pow(2)
        pred_to_gt = (sq + far).min(dim=-1).values
        gt_to_pred = sq.min(dim=1).values
        losses["center"] = _masked_mean(pred_to_gt, positive) + _masked_mean(gt_to_pred, gt_mask)

        # heading in each region's frame: gt yaw minus the region orientation
        assigned = torch.gather(gt_boxes, 1, assignment.unsqueeze(-1).expand(-1, -1, 7))
        assigned_label = torch.gather(gt_labels, 1, assignment)
        region_angle = td["region", "orientation"].to(centre.dtype) * (TWO_PI / self.num_rotations)
        head = {k: td["proposal", k] for k in HEAD_TERMS_KEYS}
        losses.update(heading_size_semantic_terms(self.box_coder, head, assigned, assigned_label, region_angle, positive))

        box = (losses["center"] + 0.1 * losses["heading_class"] + losses["heading_residual"]
               + 0.1 * losses["size_class"] + losses["size_residual"])
        total = losses["vote"] + self.objectness_weight * losses["objectness"] + box + self.semantic_weight * losses["semantic"]
        losses["detection"] = total
        return TensorDict({"loss": losses}, batch_size=[])


class SeedLoss(TensorDictModuleBase):
    """EON's seed losses: ("loss", "foreground") weighted BCE (0.25 bg / 1.0 fg) and
    ("loss", "orientation"), the symmetry-aware orientation cross-entropy on foreground seeds."""

    def __init__(self, num_rotations: int, background_weight: float = 0.25, foreground_weight: float = 1.0):
        super().__init__()
        self.num_rotations = num_rotations
        self.background_weight = background_weight
        self.foreground_weight = foreground_weight
        self.in_keys = [("seed", "xyz"), ("seed", "index"), ("seed", "foreground_logits"), ("seed", "orientation_logits"),
                        "instance", ("gt", "boxes"), ("gt", "labels"), ("gt", "symmetry")]
        self.out_keys = [("loss", "foreground"), ("loss", "orientation")]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        labels = seed_labels(td, self.num_rotations)
        foreground = labels["foreground"]
        weight = torch.where(foreground, self.foreground_weight, self.background_weight)
        bce = F.binary_cross_entropy_with_logits(td["seed", "foreground_logits"], foreground.float(), reduction="none")
        foreground_loss = (bce * weight).sum() / weight.sum()
        # float32 even under autocast (bf16 logits would give a bf16 loss); a no-op in float32
        log_probs = torch.log_softmax(td["seed", "orientation_logits"].float(), dim=-1)
        # minimum CE over equivalent bins == -log of the largest equivalent probability
        best = log_probs.masked_fill(~labels["equivalent_bins"], -math.inf).amax(dim=-1)
        best = torch.where(foreground, best, torch.zeros_like(best))
        return TensorDict({"loss": {"foreground": foreground_loss, "orientation": _masked_mean(-best, foreground)}}, batch_size=[])


class DetectionLoss(TensorDictModuleBase):
    """The detector's whole loss: VoteNet's terms, plus EON's seed terms when ``seed_loss`` is given.

    ("loss", "total") = scale * (detection + seed_weight * (foreground + orientation)); the
    authors (and VoteNet) scale the sum by 10.
    """

    def __init__(self, detection: VoteNetLoss, seed_loss: SeedLoss | None = None, seed_weight: float = 0.1, scale: float = 10.0):
        super().__init__()
        self.detection = detection
        self.seed_loss = seed_loss
        self.seed_weight = seed_weight
        self.scale = scale
        self.in_keys = list(dict.fromkeys(detection.in_keys + (seed_loss.in_keys if seed_loss else [])))
        self.out_keys = detection.out_keys + (seed_loss.out_keys if seed_loss else []) + [("loss", "total")]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        losses = self.detection(td)
        total = losses["loss", "detection"]
        if self.seed_loss is not None:
            seed = self.seed_loss(td)
            losses.update(seed)
            total = total + self.seed_weight * (seed["loss", "foreground"] + seed["loss", "orientation"])
        losses.set(("loss", "total"), self.scale * total)
        return losses


class AuxiliaryLoss(TensorDictModuleBase):
    """A detector loss plus one extra term: ("loss", "total") += scale * weight * extra.

    ``base`` is a `DetectionLoss` (its ``scale`` is reused), ``extra`` a loss module
    writing ("loss", ``name``).
    """

    def __init__(self, base: TensorDictModuleBase, extra: TensorDictModuleBase, name: str, weight: float):
        super().__init__()
        self.base = base
        self.extra = extra
        self.name = name
        self.weight = weight
        self.in_keys = list(dict.fromkeys(base.in_keys + extra.in_keys))
        self.out_keys = base.out_keys + [("loss", name)]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        losses = self.base(td)
        term = self.extra(td)["loss", self.name]
        losses.set(("loss", self.name), term)
        losses.set(("loss", "total"), losses["loss", "total"] + self.base.scale * self.weight * term)
        return losses
