"""PointRCNN's losses (Shi et al. 2019; OpenPCDet v0.3), with EON's orientation term.

Stage one, on the seeds: sigmoid focal loss for foreground segmentation (alpha 0.25, gamma 2,
normalised by the number of foreground seeds; foreground = inside a gt box); on foreground seeds,
in the seed's frame g~ (the frame the head predicts in): x / y bin cross-entropy + residual
smooth-L1, z offset, heading bin CE + residual, size residual (class mean anchored) and class
CE. EON adds the symmetry-aware orientation cross-entropy of `eon.stages.losses.SeedLoss`.
Stage two, on the RoIs (in training the ones `eon.models.pointrcnn.roi.RoISampling` drew, with
its IoU and gt assignment; otherwise every RoI against its best gt of any class): the confidence
BCE with ``confidence_target`` "binary" (OpenPCDet's PointRCNN, CLS_SCORE_TYPE cls: 1 above IoU
0.6, 0 below 0.45, RoIs in between ignored) or "iou" (PV-RCNN's IoU-guided target clamp((IoU -
0.45) / (0.6 - 0.45), 0, 1) on every RoI), over the non-padded RoIs; on
RoIs with IoU > 0.55 smooth-L1 box residuals (`eon.models.pointrcnn.refine.encode_residuals`,
the yaw target taken modulo pi: a box turned by pi is the same box, as in OpenPCDet) and
OpenPCDet's corner loss: the decoded box's 8 corners against the gt's or the gt turned by pi's
(the nearer, per corner), Huber (delta 1), mean over the corners.

Returns a new TensorDict (batch size []) with ("loss", name) scalars and ("loss", "total").
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor

from eon.data.labels import gather_per_point
from eon.geometry.box_coder import BoxCoder
from eon.geometry.boxes import box_corners
from eon.geometry.group import TWO_PI, group_matrices, rotate_by_matrices, wrap_angle
from eon.stages.losses import SeedLoss, _huber, _masked_mean, sigmoid_focal_loss
from eon.models.pointrcnn.points import BinCoder, pick
from eon.models.pointrcnn.refine import decode_residuals, encode_residuals
from eon.models.pointrcnn.roi import best_gt_iou, safe_gt
from eon.stages.suspension import seed_labels

WEIGHT_NAMES = ("segmentation", "orientation", "point_class", "point_box", "rcnn_confidence", "rcnn_box",
                "rcnn_corner")
# a box turned by pi about its centre has the corners of the box, reordered: (x, y) -> (-x, -y)
# (corner order of `eon.geometry.boxes`)
_TURNED_CORNERS = (2, 3, 0, 1, 6, 7, 4, 5)


def class_balance_weights(label: Tensor, foreground: Tensor) -> Tensor:
    """Per-seed weights [B,S] over the batch: 1 for background, and for a foreground seed of class
    c, n_fg / (n_classes_present * n_c), so every class present has the same total weight and the
    foreground's total stays n_fg."""
    weights = torch.ones_like(label, dtype=torch.float32)
    fg_labels = label[foreground]
    if fg_labels.numel() == 0:
        return weights
    counts = torch.bincount(fg_labels, minlength=int(fg_labels.max()) + 1).float()
    present = int((counts > 0).sum())
    weights[foreground] = fg_labels.numel() / (present * counts[fg_labels])
    return weights


def corner_loss(boxes: Tensor, targets: Tensor) -> Tensor:
    """OpenPCDet's corner loss of boxes [...,7] against targets [...,7] -> [...].

    Per corner the distance to the target's corner or to the target turned by pi's, the nearer;
    Huber (delta 1) of it, mean over the 8 corners. Zero for the target and the target turned by pi.
    """
    corners, target = box_corners(boxes), box_corners(targets)
    turned = target[..., _TURNED_CORNERS, :]
    distance = torch.minimum((corners - target).norm(dim=-1), (corners - turned).norm(dim=-1))
    return _huber(distance).mean(dim=-1)


class PointRCNNLoss(TensorDictModuleBase):
    """Both stages' losses; see the module doc. ``weights`` maps `WEIGHT_NAMES` to factors."""

    def __init__(
        self,
        loc_coder: BinCoder,
        box_coder: BoxCoder,
        num_rotations: int,
        focal_alpha: float = 0.25,
        focal_gamma: float = 2.0,
        reg_iou: float = 0.55,
        confidence_iou: tuple[float, float] = (0.45, 0.6),
        confidence_target: str = "binary",
        weights: dict[str, float] | None = None,
        segmentation_balance: str = "none",
    ):
        super().__init__()
        self.loc_coder, self.box_coder, self.num_rotations = loc_coder, box_coder, num_rotations
        self.focal_alpha, self.focal_gamma = focal_alpha, focal_gamma
        self.reg_iou, self.confidence_iou = reg_iou, tuple(confidence_iou)
        if confidence_target not in ("binary", "iou"):
            raise ValueError(f"confidence_target must be 'binary' or 'iou', got {confidence_target!r}")
        self.confidence_target = confidence_target
        if segmentation_balance not in ("none", "class"):
            raise ValueError(f"segmentation_balance must be 'none' or 'class', got {segmentation_balance!r}")
        self.segmentation_balance = segmentation_balance
        self.weights = {name: 1.0 for name in WEIGHT_NAMES}
        unknown = set(weights or {}) - set(WEIGHT_NAMES)
        if unknown:
            raise ValueError(f"unknown PointRCNN loss weight(s) {sorted(unknown)}; allowed: {', '.join(WEIGHT_NAMES)}")
        self.weights.update(weights or {})
        self.seed_loss = SeedLoss(num_rotations)
        self.register_buffer("rotations", group_matrices(num_rotations), persistent=False)
        self.in_keys = list(dict.fromkeys(self.seed_loss.in_keys + [
            ("seed", "orientation"), ("gt", "mask"), ("roi", "boxes"), ("roi", "mask"),
            ("proposal", "confidence_logits"), ("proposal", "box_residuals"),
        ] + [("point", k) for k in ("x_bin_logits", "x_residuals", "y_bin_logits", "y_residuals", "z_offset",
                                    "heading_logits", "heading_residuals", "size_residuals", "class_logits")]))
        self.names = ["segmentation", "orientation", "point_class", "point_location", "point_heading", "point_size",
                      "rcnn_confidence", "rcnn_box", "rcnn_corner"]
        self.out_keys = [("loss", n) for n in self.names] + [("loss", "total")]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        losses = {}
        labels = seed_labels(td, self.num_rotations)
        foreground = labels["foreground"]
        fg = foreground.float()
        focal = sigmoid_focal_loss(td["seed", "foreground_logits"], fg, self.focal_alpha, self.focal_gamma)
        if self.segmentation_balance == "class":
            focal = focal * class_balance_weights(labels["label"], foreground)
        losses["segmentation"] = focal.sum() / fg.sum().clamp_min(1.0)
        losses["orientation"] = self.seed_loss(td)["loss", "orientation"]
        losses.update(self._point_box_losses(td, labels))
        losses.update(self._rcnn_losses(td))

        w = self.weights
        total = (w["segmentation"] * losses["segmentation"] + w["orientation"] * losses["orientation"]
                 + w["point_class"] * losses["point_class"]
                 + w["point_box"] * (losses["point_location"] + losses["point_heading"] + losses["point_size"])
                 + w["rcnn_confidence"] * losses["rcnn_confidence"] + w["rcnn_box"] * losses["rcnn_box"]
                 + w["rcnn_corner"] * losses["rcnn_corner"])
        losses["total"] = total
        return TensorDict({"loss": losses}, batch_size=[])

    def _point_box_losses(self, td: TensorDictBase, labels: TensorDict) -> dict[str, Tensor]:
        """Bin-based box losses of foreground seeds, targets in each seed's frame g~."""
        p = td["point"]
        foreground = labels["foreground"]
        orientation = td["seed", "orientation"]
        inverse = self.rotations.to(p["z_offset"].dtype)[orientation].transpose(-1, -2)  # R(g~)^-1
        offset = rotate_by_matrices(inverse, labels["vote_target"])  # centre - seed, seed frame
        yaw = wrap_angle(labels["yaw"] - orientation.to(offset.dtype) * (TWO_PI / self.num_rotations))
        instance = torch.gather(td["instance"], 1, td["seed", "index"])
        size = gather_per_point(td["gt", "boxes"][..., 3:6], instance, 1.0)
        label = labels["label"].clamp_min(0)

        location = 0.0
        for axis, name in ((0, "x"), (1, "y")):
            bins, residual = self.loc_coder.encode(offset[..., axis])
            logits = p[f"{name}_bin_logits"]
            location = location + F.cross_entropy(logits.transpose(1, 2), bins, reduction="none")
            location = location + _huber(pick(p[f"{name}_residuals"], bins) - residual)
        location = location + _huber(p["z_offset"] - offset[..., 2])

        heading_bin, heading_res = self.box_coder.encode_heading(yaw)
        heading = F.cross_entropy(p["heading_logits"].transpose(1, 2), heading_bin, reduction="none")
        heading = heading + _huber(pick(p["heading_residuals"], heading_bin) - heading_res)

        size_target = self.box_coder.encode_size(size, label)
        size_loss = _huber(pick(p["size_residuals"], label) - size_target).sum(dim=-1)
        point_class = F.cross_entropy(p["class_logits"].transpose(1, 2), label, reduction="none")
        return {
            "point_class": _masked_mean(point_class, foreground),
            "point_location": _masked_mean(location, foreground),
            "point_heading": _masked_mean(heading, foreground),
            "point_size": _masked_mean(size_loss, foreground),
        }

    def _rcnn_losses(self, td: TensorDictBase) -> dict[str, Tensor]:
        """IoU-guided confidence, residual regression and corner loss of the RoIs."""
        rois, valid = td["roi", "boxes"].detach(), td["roi", "mask"]
        gt_safe = safe_gt(td["gt", "boxes"], td["gt", "mask"])  # padded rows: a far unit box (finite targets)
        if ("roi", "target_iou") in td.keys(include_nested=True):  # RoISampling's assignment (training)
            best_iou, assignment = td["roi", "target_iou"], td["roi", "gt_index"]
        else:
            best_iou, assignment = best_gt_iou(rois, td["gt", "boxes"], td["gt", "mask"])
        low, high = self.confidence_iou
        if self.confidence_target == "binary":
            confidence_target = (best_iou > high).to(best_iou.dtype)
            scored = valid & ((best_iou > high) | (best_iou < low))
        else:
            confidence_target = ((best_iou - low) / (high - low)).clamp(0.0, 1.0)
            scored = valid
        confidence = F.binary_cross_entropy_with_logits(
            td["proposal", "confidence_logits"], confidence_target, reduction="none"
        )
        assigned = torch.gather(gt_safe, 1, assignment.unsqueeze(-1).expand(-1, -1, 7))
        target = encode_residuals(assigned, rois)
        target = torch.cat([target[..., :6], wrap_angle(2 * target[..., 6:]) / 2], dim=-1)  # yaw modulo pi
        residuals = td["proposal", "box_residuals"]
        regression = _huber(residuals - target).sum(dim=-1)
        corners = corner_loss(decode_residuals(residuals, rois), assigned)
        positive = valid & (best_iou > self.reg_iou)
        return {"rcnn_confidence": _masked_mean(confidence, scored), "rcnn_box": _masked_mean(regression, positive),
                "rcnn_corner": _masked_mean(corners, positive)}
