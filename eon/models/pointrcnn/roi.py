"""PointRCNN RoIs: proposals selected by NMS, sampled for training, and the points pooled inside each.

Selection: the ``num_candidates`` stage-one boxes with the highest foreground probability, then
greedy bird's-eye NMS, then the first ``num_rois`` kept (``num_train_rois`` in training mode;
OpenPCDet: 100 / 512). Scores are rotation invariant and ties go to the lower seed index (which
is invariant too, FPS indices are), so an equivariant stage one gives the same RoIs, rotated, on
a rotated scene. Fewer survivors than ``num_rois`` are padded with copies of the best RoI (mask
False), so padding rotates with the scene as well.

Sampling (training only, OpenPCDet's proposal target layer): a fixed number of the selected RoIs
per scene, half foreground, with their assigned gt box (`RoISampling`). In eval mode it is the
identity, so `eon verify` sees the selected RoIs.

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
from eon.geometry.iou import box_iou_3d
from eon.geometry.nms import nms_3d
from eon.ops import gather

# what RoISelection writes under "roi", one row per RoI
ROI_KEYS = ("boxes", "scores", "class_probs", "labels", "orientation", "index", "mask")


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
    [B,R] that seed, (roi, mask) bool [B,R] (False: padding). R = ``num_rois`` in eval mode,
    ``num_train_rois`` (default: the same) in training mode. Nothing here is differentiable.
    """

    def __init__(self, num_candidates: int = 512, num_rois: int = 100, nms_iou: float = 0.8,
                 num_train_rois: int | None = None):
        super().__init__()
        num_train_rois = num_rois if num_train_rois is None else num_train_rois
        if num_candidates < 1 or min(num_rois, num_train_rois) < 1 or not 0.0 < nms_iou <= 1.0:
            raise ValueError("RoI selection needs num_candidates >= 1, num_rois >= 1, num_train_rois >= 1 "
                             "and nms_iou in (0, 1]")
        self.num_candidates, self.num_rois, self.nms_iou = num_candidates, num_rois, nms_iou
        self.num_train_rois = num_train_rois
        self.in_keys = [("point", k) for k in ("boxes", "scores", "class_probs", "labels", "has_frame")]
        self.in_keys.append(("seed", "orientation"))
        self.out_keys = [("roi", k) for k in ROI_KEYS]

    def select(self, boxes: Tensor, scores: Tensor, has_frame: Tensor, num_rois: int | None = None
               ) -> tuple[Tensor, Tensor]:
        """One scene: boxes [S,7], scores [S], has_frame [S] -> (seed indices [R], mask [R]).

        R = ``num_rois``, by default the count of the current mode (eval / training)."""
        if num_rois is None:
            num_rois = self.num_train_rois if self.training else self.num_rois
        scores = scores.masked_fill(~has_frame, -1.0)  # probabilities are >= 0
        order = torch.argsort(scores, descending=True, stable=True)[: self.num_candidates]
        order = order[scores[order] >= 0]
        kept = order[nms_3d(boxes[order], scores[order], self.nms_iou, bev=True, max_kept=num_rois)]
        mask = torch.zeros(num_rois, dtype=torch.bool, device=boxes.device)
        mask[: len(kept)] = True
        first = kept[:1] if len(kept) else torch.zeros(1, dtype=torch.long, device=boxes.device)
        index = torch.cat([kept, first.expand(num_rois - len(kept))])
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


def safe_gt(gt_boxes: Tensor, gt_mask: Tensor) -> Tensor:
    """gt boxes [B,K,7] with padded rows (zeros: invalid for IoU) replaced by a unit box far away."""
    far = torch.tensor([1e4, 1e4, 1e4, 1.0, 1.0, 1.0, 0.0], dtype=gt_boxes.dtype, device=gt_boxes.device)
    return torch.where(gt_mask.unsqueeze(-1), gt_boxes, far)


def best_gt_iou(rois: Tensor, gt_boxes: Tensor, gt_mask: Tensor, roi_labels: Tensor | None = None,
                gt_labels: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Each RoI's best 3D IoU with a valid gt box and that box's index: [B,R] float, [B,R] long.

    rois [B,R,7], gt_boxes [B,K,7], gt_mask [B,K]. With labels (roi_labels [B,R], gt_labels
    [B,K]) only gt of the RoI's class count. No candidate: IoU 0, index 0.
    """
    if gt_boxes.shape[1] == 0:
        return rois.new_zeros(rois.shape[:2]), torch.zeros(rois.shape[:2], dtype=torch.long, device=rois.device)
    keep = gt_mask.unsqueeze(1)  # [B,1,K]
    if roi_labels is not None:
        keep = keep & (roi_labels.unsqueeze(-1) == gt_labels.unsqueeze(1))
    iou = box_iou_3d(rois, safe_gt(gt_boxes, gt_mask)).masked_fill(~keep, 0.0)  # [B,R,K]
    return iou.max(dim=-1)


def _draw(pool: Tensor, count: int) -> Tensor:
    """``count`` members of ``pool`` (indices [N]) at random: without replacement while the pool
    lasts (all of it, shuffled, when N <= count), the rest with replacement."""
    if count <= 0 or len(pool) == 0:
        return pool[:0]
    order = torch.randperm(len(pool))[:count]
    if len(pool) < count:
        order = torch.cat([order, torch.randint(len(pool), (count - len(pool),))])
    return pool[order.to(pool.device)]


class RoISampling(TensorDictModuleBase):
    """Training-time RoI sampling (OpenPCDet v0.3's proposal target layer); eval mode: identity.

    Reads the (roi, ...) entries of `RoISelection` and (gt, boxes/labels/mask). Every RoI gets
    its best 3D IoU with a gt box; with ``by_class`` only gt of the RoI's predicted class count
    (OpenPCDet's SAMPLE_ROI_BY_EACH_CLASS, True for PointRCNN), so a Car RoI on a Cyclist is
    background. Per scene ``num_rois`` valid RoIs are drawn (mask False rows never are):

    - foreground, IoU >= ``fg_iou``: up to round(``fg_ratio`` * num_rois);
    - background for the rest: a ``hard_bg_ratio`` share hard (``easy_bg_iou`` <= IoU <
      ``fg_iou``, as many as there are), the remainder easy (IoU < ``easy_bg_iou``); one pool
      takes all when the other is empty;
    - no foreground: all background; no background: all foreground.

    A pool is drawn from without replacement while it lasts and with replacement beyond
    (OpenPCDet draws background with replacement even from a large pool); foreground rows come
    first. A scene without a valid RoI keeps RoISelection's padding (row 0, mask False).

    Writes every (roi, ...) entry of `ROI_KEYS` again with the sampled rows [B,num_rois,...], and
    (roi, target_iou) [B,num_rois] (0 for padding) and (roi, gt_index) long [B,num_rois], the
    assignment the loss uses. Draws come from torch's global (CPU) RNG, which the trainer seeds
    every step, so a resumed run repeats them.
    """

    def __init__(self, num_rois: int = 128, fg_ratio: float = 0.5, fg_iou: float = 0.55, easy_bg_iou: float = 0.1,
                 hard_bg_ratio: float = 0.8, by_class: bool = True):
        super().__init__()
        if num_rois < 1 or not 0.0 <= fg_ratio <= 1.0 or not 0.0 <= hard_bg_ratio <= 1.0:
            raise ValueError(f"RoI sampling needs roi_per_scene >= 1 and fg_ratio, hard_bg_ratio in [0, 1], got "
                             f"{num_rois}, {fg_ratio}, {hard_bg_ratio}")
        if not 0.0 <= easy_bg_iou <= fg_iou <= 1.0 or fg_iou == 0.0:
            raise ValueError(f"RoI sampling needs 0 <= easy_bg_iou <= fg_iou <= 1 and fg_iou > 0, got "
                             f"easy_bg_iou={easy_bg_iou}, fg_iou={fg_iou}")
        self.num_rois, self.fg_ratio, self.fg_iou = num_rois, fg_ratio, fg_iou
        self.easy_bg_iou, self.hard_bg_ratio, self.by_class = easy_bg_iou, hard_bg_ratio, by_class
        self.in_keys = [("roi", k) for k in ROI_KEYS] + [("gt", k) for k in ("boxes", "labels", "mask")]
        self.out_keys = [("roi", k) for k in ROI_KEYS] + [("roi", "target_iou"), ("roi", "gt_index")]

    def sample(self, iou: Tensor, valid: Tensor) -> Tensor:
        """One scene: best IoU [R], valid [R] -> row indices long [num_rois] (foreground first)."""
        fg = torch.nonzero(valid & (iou >= self.fg_iou)).squeeze(-1)
        hard = torch.nonzero(valid & (iou < self.fg_iou) & (iou >= self.easy_bg_iou)).squeeze(-1)
        easy = torch.nonzero(valid & (iou < self.easy_bg_iou)).squeeze(-1)
        n, num_bg_pool = self.num_rois, len(hard) + len(easy)
        if len(fg) + num_bg_pool == 0:
            return torch.zeros(n, dtype=torch.long, device=iou.device)
        num_fg = n if num_bg_pool == 0 else min(int(round(self.fg_ratio * n)), len(fg))
        num_bg = n - num_fg
        if len(hard) and len(easy):
            num_hard = min(int(num_bg * self.hard_bg_ratio), len(hard))
        else:
            num_hard = num_bg if len(hard) else 0
        return torch.cat([_draw(fg, num_fg), _draw(hard, num_hard), _draw(easy, num_bg - num_hard)])

    @torch.no_grad()
    def forward(self, td: TensorDictBase) -> TensorDictBase:
        if not self.training:
            return td
        labels = (td["roi", "labels"], td["gt", "labels"]) if self.by_class else (None, None)
        iou, gt_index = best_gt_iou(td["roi", "boxes"], td["gt", "boxes"], td["gt", "mask"], *labels)
        valid = td["roi", "mask"]
        index = torch.stack([self.sample(iou[b], valid[b]) for b in range(iou.shape[0])])
        for key in ROI_KEYS:
            td.set(("roi", key), gather(td["roi", key], index))
        td.set(("roi", "target_iou"), torch.gather(iou * valid, 1, index))
        td.set(("roi", "gt_index"), torch.gather(gt_index, 1, index))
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
