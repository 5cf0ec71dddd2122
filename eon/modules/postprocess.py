"""Post-processing: scene-frame proposals to final detections (VoteNet's evaluation protocol).

Class-aware oriented 3D NMS (IoU threshold 0.25) over the proposals, scored by objectness and
labelled by their arg-max class; then, with ``per_class_proposals`` (VoteNet's default for
evaluation), each kept box is emitted once per class with score objectness * P(class), and
detections scoring below ``conf_threshold`` are dropped.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from eon.geometry.nms import batched_nms_3d


class PostProcess(TensorDictModuleBase):
    """Reads (proposal, boxes) [B,R,7], (proposal, objectness) [B,R], (proposal, class_probs) [B,R,C].

    Writes (detection, boxes) [B,D,7], (detection, scores) [B,D], (detection, labels) long [B,D]
    and (detection, mask) bool [B,D], padded to D = R*C (per-class) or R, sorted by score.
    """

    def __init__(self, conf_threshold: float = 0.05, nms_iou: float = 0.25, per_class_proposals: bool = True):
        super().__init__()
        self.conf_threshold = conf_threshold
        self.nms_iou = nms_iou
        self.per_class_proposals = per_class_proposals
        self.in_keys = [("proposal", "boxes"), ("proposal", "objectness"), ("proposal", "class_probs")]
        self.out_keys = [("detection", k) for k in ("boxes", "scores", "labels", "mask")]

    @torch.no_grad()
    def forward(self, td: TensorDictBase) -> TensorDictBase:
        boxes_all = td["proposal", "boxes"].detach()
        objectness_all = td["proposal", "objectness"].detach()
        probs_all = td["proposal", "class_probs"].detach()
        batch, num_regions, num_classes = probs_all.shape
        width = num_regions * num_classes if self.per_class_proposals else num_regions
        out_boxes = boxes_all.new_zeros(batch, width, 7)
        out_scores = boxes_all.new_zeros(batch, width)
        out_labels = torch.zeros(batch, width, dtype=torch.long, device=boxes_all.device)
        out_mask = torch.zeros(batch, width, dtype=torch.bool, device=boxes_all.device)
        for b in range(batch):
            labels = probs_all[b].argmax(dim=-1)
            keep = batched_nms_3d(boxes_all[b], objectness_all[b], labels, self.nms_iou)
            boxes = boxes_all[b, keep]
            if self.per_class_proposals:
                scores = objectness_all[b, keep, None] * probs_all[b, keep]  # [n,C]
                boxes = boxes.unsqueeze(1).expand(-1, num_classes, 7).reshape(-1, 7)
                labels = torch.arange(num_classes, device=boxes.device).repeat(len(keep))
                scores = scores.reshape(-1)
            else:
                scores = objectness_all[b, keep]
                labels = labels[keep]
            passed = scores > self.conf_threshold
            boxes, scores, labels = boxes[passed], scores[passed], labels[passed]
            order = torch.argsort(scores, descending=True, stable=True)
            n = len(order)
            out_boxes[b, :n] = boxes[order]
            out_scores[b, :n] = scores[order]
            out_labels[b, :n] = labels[order]
            out_mask[b, :n] = True
        td.set(("detection", "boxes"), out_boxes)
        td.set(("detection", "scores"), out_scores)
        td.set(("detection", "labels"), out_labels)
        td.set(("detection", "mask"), out_mask)
        return td
