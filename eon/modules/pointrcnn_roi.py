"""PointRCNN RoIs: proposals selected by NMS, and the points pooled inside each, in its frame.

Selection: the ``num_candidates`` stage-one boxes with the highest foreground probability, then
greedy bird's-eye NMS, then the first ``num_rois`` kept. Scores are rotation invariant and ties
go to the lower seed index (which is invariant too, FPS indices are), so an equivariant stage one
gives the same RoIs, rotated, on a rotated scene. Fewer survivors than ``num_rois`` are padded
with copies of the best RoI (mask False), so padding rotates with the scene as well.

Pooling (PointRCNN's canonical transformation): the seeds inside each RoI enlarged by ``margin``
on every side, the first ``num_points`` in index order (padded by repeating the first), expressed
in the RoI frame (origin at its centre, x along its yaw). Each pooled point carries its canonical
xyz, its foreground probability, its depth ``|xyz| / depth_normalizer - 0.5`` and its invariant
seed feature; all are invariant under a rotation of the scene about the sensor's z axis.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor

from eon.geometry.boxes import points_to_box_frame
from eon.geometry.group import rotate_points_yaw
from eon.geometry.nms import nms_3d
from eon.ops import gather


def to_roi_frame(points: Tensor, rois: Tensor) -> Tensor:
    """Canonical coordinates of points [B,P,3] in every RoI [B,R,7] -> [B,R,P,3]."""
    return points_to_box_frame(points, rois).transpose(1, 2)


def from_roi_frame(local: Tensor, rois: Tensor) -> Tensor:
    """Inverse of `to_roi_frame` for per-RoI points: local [B,R,M,3], rois [B,R,7] -> [B,R,M,3]."""
    return rotate_points_yaw(local, rois[..., None, 6]) + rois[..., None, :3]


class RoISelection(TensorDictModuleBase):
    """Reads (point, boxes/scores/class_probs/labels/has_frame), (seed, orientation).

    Writes (roi, boxes) [B,R,7], (roi, scores) [B,R], (roi, class_probs) [B,R,C], (roi, labels)
    [B,R], (roi, orientation) long [B,R] (g~ of the seed that proposed it), (roi, index) long
    [B,R] that seed, (roi, mask) bool [B,R] (False: padding). Nothing here is differentiable.
    """

    def __init__(self, num_candidates: int = 512, num_rois: int = 100, nms_iou: float = 0.8):
        super().__init__()
        if num_candidates < 1 or num_rois < 1 or not 0.0 < nms_iou <= 1.0:
            raise ValueError("RoI selection needs num_candidates >= 1, num_rois >= 1 and nms_iou in (0, 1]")
        self.num_candidates, self.num_rois, self.nms_iou = num_candidates, num_rois, nms_iou
        self.in_keys = [("point", k) for k in ("boxes", "scores", "class_probs", "labels", "has_frame")]
        self.in_keys.append(("seed", "orientation"))
        self.out_keys = [("roi", k) for k in ("boxes", "scores", "class_probs", "labels", "orientation", "index", "mask")]

    def select(self, boxes: Tensor, scores: Tensor, has_frame: Tensor) -> tuple[Tensor, Tensor]:
        """One scene: boxes [S,7], scores [S], has_frame [S] -> (seed indices [R], mask [R])."""
        scores = scores.masked_fill(~has_frame, -1.0)  # probabilities are >= 0
        order = torch.argsort(scores, descending=True, stable=True)[: self.num_candidates]
        order = order[scores[order] >= 0]
        kept = order[nms_3d(boxes[order], scores[order], self.nms_iou, bev=True)][: self.num_rois]
        mask = torch.zeros(self.num_rois, dtype=torch.bool, device=boxes.device)
        mask[: len(kept)] = True
        first = kept[:1] if len(kept) else torch.zeros(1, dtype=torch.long, device=boxes.device)
        index = torch.cat([kept, first.expand(self.num_rois - len(kept))])
        return index, mask

    @torch.no_grad()
    def forward(self, td: TensorDictBase) -> TensorDictBase:
        boxes = td["point", "boxes"].detach()
        if boxes.shape[1] < 1:
            raise ValueError("RoI selection got no stage-one boxes")
        picked = [self.select(boxes[b], td["point", "scores"][b].detach(), td["point", "has_frame"][b])
                  for b in range(boxes.shape[0])]
        index = torch.stack([i for i, _ in picked])
        td.set(("roi", "boxes"), gather(boxes, index))
        td.set(("roi", "scores"), gather(td["point", "scores"].detach(), index))
        td.set(("roi", "class_probs"), gather(td["point", "class_probs"].detach(), index))
        td.set(("roi", "labels"), gather(td["point", "labels"], index))
        td.set(("roi", "orientation"), gather(td["seed", "orientation"], index))
        td.set(("roi", "index"), index)
        td.set(("roi", "mask"), torch.stack([m for _, m in picked]))
        return td


def points_in_rois(points: Tensor, rois: Tensor, margin: float, num_points: int):
    """The first ``num_points`` points (index order) inside each RoI enlarged by ``margin``.

    points [B,P,3], rois [B,R,7] -> (index long [B,R,M] into points, count long [B,R] (<= M),
    local [B,R,M,3] canonical coordinates). Unused slots repeat the first hit; an empty RoI
    gives index 0 and count 0.
    """
    local_all = to_roi_frame(points, rois)  # [B,R,P,3]
    half = 0.5 * rois[..., None, 3:6] + margin
    inside = (local_all.abs() <= half).all(dim=-1)  # [B,R,P]
    num = points.shape[1]
    position = torch.arange(num, device=points.device).expand_as(inside)
    first_inside = torch.where(inside, position, num).sort(dim=-1).values[..., :num_points]
    count = inside.sum(dim=-1).clamp_max(num_points)
    if num < num_points:  # fewer points than slots: pad with "none"
        pad = first_inside.new_full((*first_inside.shape[:-1], num_points - num), num)
        first_inside = torch.cat([first_inside, pad], dim=-1)
    index = torch.where(first_inside == num, first_inside[..., :1], first_inside)
    index = torch.where(index == num, 0, index)
    local = torch.gather(local_all, 2, index.unsqueeze(-1).expand(*index.shape, 3))
    return index, count, local


class RoIPooling(TensorDictModuleBase):
    """Reads (roi, boxes), (seed, xyz), (seed, features) [B,S,C], (seed, foreground_logits).

    Writes (roi, points) [B,R,M,3] canonical xyz, (roi, point_features) [B,R,M,2+C] (foreground
    probability, depth, seed feature; detached, as PointRCNN's pooling is), (roi, point_index)
    long [B,R,M] seed indices, (roi, point_count) long [B,R]. Empty RoIs get zero inputs.
    """

    def __init__(self, num_points: int = 512, margin: float = 1.0, depth_normalizer: float = 70.0):
        super().__init__()
        if num_points < 1 or margin < 0 or not depth_normalizer > 0:
            raise ValueError("RoI pooling needs num_points >= 1, margin >= 0 and depth_normalizer > 0")
        self.num_points, self.margin, self.depth_normalizer = num_points, float(margin), float(depth_normalizer)
        self.in_keys = [("roi", "boxes"), ("seed", "xyz"), ("seed", "features"), ("seed", "foreground_logits")]
        self.out_keys = [("roi", k) for k in ("points", "point_features", "point_index", "point_count")]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        xyz = td["seed", "xyz"].detach()
        rois = td["roi", "boxes"]
        with torch.no_grad():
            index, count, local = points_in_rois(xyz, rois, self.margin, self.num_points)
        batch, num_rois, m = index.shape
        flat = index.reshape(batch, -1)
        score = torch.sigmoid(gather(td["seed", "foreground_logits"].detach(), flat))
        depth = gather(xyz, flat).norm(dim=-1) / self.depth_normalizer - 0.5
        features = gather(td["seed", "features"].detach(), flat)
        point_features = torch.cat([score.unsqueeze(-1), depth.unsqueeze(-1), features], dim=-1)
        point_features = point_features.reshape(batch, num_rois, m, -1)
        occupied = (count > 0)[..., None, None].to(local.dtype)
        td.set(("roi", "points"), local * occupied)
        td.set(("roi", "point_features"), point_features * occupied)
        td.set(("roi", "point_index"), index)
        td.set(("roi", "point_count"), count)
        return td
