"""Post-processing: scene-frame proposals to final detections (VoteNet's evaluation protocol).

Class-aware oriented 3D NMS (IoU threshold 0.25) over the proposals, scored by objectness and
labelled by their arg-max class; proposals whose objectness is not above ``conf_threshold`` are
dropped (VoteNet's ``parse_predictions``: the threshold is on the objectness, not on the
per-class score). With ``per_class_proposals`` (VoteNet's default for evaluation) each kept box is
then emitted once per class with score objectness * P(class); with ``per_class_sizes`` that copy
takes the size decoded with its own class's size cluster (an addition to VoteNet: the arg-max
cluster decodes a bed proposal that the size head calls a chair at chair size in every copy).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from eon.geometry.nms import nms_keep_mask


class PostProcess(TensorDictModuleBase):
    """Reads (proposal, boxes) [B,R,7], (proposal, objectness) [B,R], (proposal, class_probs) [B,R,C]
    and, with ``per_class_sizes``, (proposal, cluster_sizes) [B,R,C,3] (size clusters = classes).

    Writes (detection, boxes) [B,D,7], (detection, scores) [B,D], (detection, labels) long [B,D]
    and (detection, mask) bool [B,D], padded to D = R*C (per-class) or R, sorted by score.
    """

    def __init__(self, conf_threshold: float = 0.05, nms_iou: float = 0.25, per_class_proposals: bool = True,
                 per_class_sizes: bool = False):
        super().__init__()
        if per_class_sizes and not per_class_proposals:
            raise ValueError("per_class_sizes needs per_class_proposals (one box copy per class)")
        self.conf_threshold = conf_threshold
        self.nms_iou = nms_iou
        self.per_class_proposals = per_class_proposals
        self.per_class_sizes = per_class_sizes
        self.in_keys = [("proposal", "boxes"), ("proposal", "objectness"), ("proposal", "class_probs")]
        if per_class_sizes:
            self.in_keys.append(("proposal", "cluster_sizes"))
        self.out_keys = [("detection", k) for k in ("boxes", "scores", "labels", "mask")]

    @torch.no_grad()
    def forward(self, td: TensorDictBase) -> TensorDictBase:
        boxes_all = td["proposal", "boxes"].detach()
        objectness_all = td["proposal", "objectness"].detach()
        probs_all = td["proposal", "class_probs"].detach()
        batch, num_regions, num_classes = probs_all.shape
        if self.per_class_sizes:
            sizes_all = td["proposal", "cluster_sizes"].detach()
            if sizes_all.shape[-2] != num_classes:
                raise ValueError(f"per_class_sizes needs one size cluster per class: {sizes_all.shape[-2]} clusters, "
                                 f"{num_classes} classes")
        width = num_regions * num_classes if self.per_class_proposals else num_regions
        out_boxes = boxes_all.new_zeros(batch, width, 7)
        out_scores = boxes_all.new_zeros(batch, width)
        out_labels = torch.zeros(batch, width, dtype=torch.long, device=boxes_all.device)
        out_mask = torch.zeros(batch, width, dtype=torch.bool, device=boxes_all.device)
        for b in range(batch):  # fixed shapes (torch.export holds them): the dropped rows sort last
            labels = probs_all[b].argmax(dim=-1)
            # proposals by descending objectness, the order in which NMS keeps them
            keep = nms_keep_mask(boxes_all[b], objectness_all[b], labels, self.nms_iou)
            keep &= objectness_all[b] > self.conf_threshold
            ranked = torch.argsort(objectness_all[b], descending=True, stable=True)
            keep, boxes = keep[ranked], boxes_all[b, ranked]
            if self.per_class_proposals:
                scores = (objectness_all[b, ranked, None] * probs_all[b, ranked]).reshape(-1)  # [R*C]
                boxes = boxes.unsqueeze(1).expand(-1, num_classes, 7).clone()  # [R,C,7]
                if self.per_class_sizes:
                    boxes[..., 3:6] = sizes_all[b, ranked]
                boxes = boxes.reshape(-1, 7)
                labels = torch.arange(num_classes, device=boxes.device).repeat(num_regions)
                keep = keep.repeat_interleave(num_classes)
            else:
                scores = objectness_all[b, ranked]
                labels = labels[ranked]
            # scores >= 0, so the kept rows come first, in the order of sorting them alone
            order = torch.argsort(torch.where(keep, scores, -1.0), descending=True, stable=True)
            kept = keep[order]
            out_boxes[b] = torch.where(kept[:, None], boxes[order], 0.0)
            out_scores[b] = torch.where(kept, scores[order], 0.0)
            out_labels[b] = torch.where(kept, labels[order], 0)
            out_mask[b] = kept
        td.set(("detection", "boxes"), out_boxes)
        td.set(("detection", "scores"), out_scores)
        td.set(("detection", "labels"), out_labels)
        td.set(("detection", "mask"), out_mask)
        return td
