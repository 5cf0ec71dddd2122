"""Resumption (paper Sec. 4.4): region-frame boxes back into the scene frame.

A box predicted in the region frame h~ with centre offset c_inv and yaw theta_inv becomes
    centre = region_xyz + R(h~) c_inv,   yaw = theta_inv + angle(h~),   sizes unchanged.
(The paper writes theta_inv - h~ and R^-1 with h~ defined as the inverse rotation: same map.)
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor

from eon.geometry.box_coder import BoxCoder
from eon.geometry.group import TWO_PI, group_matrices, wrap_angle
from eon.geometry.group import rotate_by_matrices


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
        self.in_keys = [("region", "xyz"), ("region", "orientation")] + [("proposal", k) for k in HEAD_KEYS]
        self.out_keys = [("proposal", k) for k in RESUMED_KEYS]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        head = {k: td["proposal", k] for k in HEAD_KEYS}
        out = resume(self.box_coder, self.rotations, td["region", "xyz"], td["region", "orientation"], head)
        for key, value in out.items():
            td.set(("proposal", key), value)
        return td


HEAD_KEYS = ("objectness_logits", "center_offset", "heading_logits", "heading_residuals", "size_logits",
             "size_residuals", "class_logits")
RESUMED_KEYS = ("center", "boxes", "cluster_sizes", "objectness", "class_probs")


def resume(box_coder: BoxCoder, rotations: Tensor, xyz: Tensor, orientation: Tensor, head: dict[str, Tensor]) -> dict[str, Tensor]:
    """Frame-local head outputs (`ProposalHead`, keys ``HEAD_KEYS``) of boxes anchored at ``xyz``
    [B,R,3] (scene frame) in frames ``orientation`` long [B,R] (elements of C_N, ``rotations``
    [N,3,3]) -> scene-frame ``RESUMED_KEYS`` (shapes in `Resumption`)."""
    num_rotations = rotations.shape[0]
    offset = head["center_offset"]
    rotation = rotations.to(offset.dtype)[orientation]
    centre = xyz + rotate_by_matrices(rotation, offset)

    heading_bin = head["heading_logits"].argmax(dim=-1, keepdim=True)
    heading_res = torch.gather(head["heading_residuals"], -1, heading_bin).squeeze(-1)
    yaw_region = box_coder.decode_heading(heading_bin.squeeze(-1), heading_res)
    yaw = wrap_angle(yaw_region + orientation.to(offset.dtype) * (TWO_PI / num_rotations))

    # every cluster's size [B,R,S,3]; an untrained head can decode non-positive sizes, and
    # boxes must stay valid for IoU/NMS
    residuals = head["size_residuals"]
    clusters = torch.arange(residuals.shape[-2], device=residuals.device)
    cluster_sizes = box_coder.decode_size(clusters, residuals).clamp_min(1e-3)
    size_cluster = head["size_logits"].argmax(dim=-1)
    size = torch.gather(cluster_sizes, -2, size_cluster[..., None, None].expand(*size_cluster.shape, 1, 3)).squeeze(-2)
    return {
        "center": centre,
        "boxes": torch.cat([centre, size, yaw.unsqueeze(-1)], dim=-1),
        "cluster_sizes": cluster_sizes,
        "objectness": torch.softmax(head["objectness_logits"], dim=-1)[..., 1],
        "class_probs": torch.softmax(head["class_logits"], dim=-1),
    }
