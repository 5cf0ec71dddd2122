"""Resumption (paper Sec. 4.4): region-frame boxes back into the scene frame.

A box predicted in the region frame h~ with centre offset c_inv and yaw theta_inv becomes
    centre = region_xyz + R(h~) c_inv,   yaw = theta_inv + angle(h~),   sizes unchanged.
(The paper writes theta_inv - h~ and R^-1 with h~ defined as the inverse rotation: same map.)
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from eon.geometry.box_coder import BoxCoder
from eon.geometry.group import TWO_PI, group_matrices, wrap_angle
from eon.modules.voting import rotate_by_matrices


class Resumption(TensorDictModuleBase):
    """Reads (region, xyz), (region, orientation) and the region-frame (proposal, ...) keys.

    Writes (proposal, center) [B,R,3] scene frame (differentiable), (proposal, boxes) [B,R,7]
    scene-frame boxes from the arg-max heading bin and size cluster, (proposal, cluster_sizes)
    [B,R,S,3] the size decoded with each of the S size clusters, (proposal, objectness) [B,R] and
    (proposal, class_probs) [B,R,C] probabilities.
    """

    def __init__(self, box_coder: BoxCoder, num_rotations: int):
        super().__init__()
        self.box_coder = box_coder
        self.num_rotations = num_rotations
        self.register_buffer("rotations", group_matrices(num_rotations), persistent=False)
        self.in_keys = [("region", "xyz"), ("region", "orientation")] + [
            ("proposal", k) for k in ("objectness_logits", "center_offset", "heading_logits",
                                      "heading_residuals", "size_logits", "size_residuals", "class_logits")
        ]
        self.out_keys = [("proposal", k) for k in ("center", "boxes", "cluster_sizes", "objectness", "class_probs")]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        orientation = td["region", "orientation"]
        offset = td["proposal", "center_offset"]
        rotation = self.rotations.to(offset.dtype)[orientation]
        centre = td["region", "xyz"] + rotate_by_matrices(rotation, offset)

        heading_bin = td["proposal", "heading_logits"].argmax(dim=-1, keepdim=True)
        heading_res = torch.gather(td["proposal", "heading_residuals"], -1, heading_bin).squeeze(-1)
        yaw_region = self.box_coder.decode_heading(heading_bin.squeeze(-1), heading_res)
        yaw = wrap_angle(yaw_region + orientation.to(offset.dtype) * (TWO_PI / self.num_rotations))

        # every cluster's size [B,R,S,3]; an untrained head can decode non-positive sizes, and
        # boxes must stay valid for IoU/NMS
        residuals = td["proposal", "size_residuals"]
        clusters = torch.arange(residuals.shape[-2], device=residuals.device)
        cluster_sizes = self.box_coder.decode_size(clusters, residuals).clamp_min(1e-3)
        size_cluster = td["proposal", "size_logits"].argmax(dim=-1)
        size = torch.gather(cluster_sizes, -2, size_cluster[..., None, None].expand(*size_cluster.shape, 1, 3)).squeeze(-2)

        td.set(("proposal", "center"), centre)
        td.set(("proposal", "boxes"), torch.cat([centre, size, yaw.unsqueeze(-1)], dim=-1))
        td.set(("proposal", "cluster_sizes"), cluster_sizes)
        td.set(("proposal", "objectness"), torch.softmax(td["proposal", "objectness_logits"], dim=-1)[..., 1])
        td.set(("proposal", "class_probs"), torch.softmax(td["proposal", "class_logits"], dim=-1))
        return td
