"""PointRCNN stage two: refine each RoI from the points pooled in its canonical frame.

A small PointNet++ (OpenPCDet's PointRCNN head, shrunk by config) reads each RoI's pooled points:
canonical xyz + foreground probability + depth lifted by an MLP, merged with the seed features,
SA layers, then a global max-pool. The head predicts an IoU-guided confidence and box residuals
in the RoI frame (OpenPCDet's residual coder with the RoI as anchor):
    centre = roi_centre + R(roi_yaw) (r_x * d, r_y * d, r_z * dz_roi),  d = the RoI's BEV diagonal
    size   = roi_size * exp(r_size),   yaw = roi_yaw + r_yaw.
Every input is invariant (canonical frame), so with equivariant RoIs the refined boxes rotate
with the scene.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor, nn

from eon.geometry.group import rotate_points_yaw, wrap_angle
from eon.nn.mlp import SharedMLP
from eon.nn.pointnet2 import SetAbstraction


def encode_residuals(boxes: Tensor, rois: Tensor) -> Tensor:
    """Targets [...,7] of boxes [...,7] w.r.t. rois [...,7] (see module doc; inverse of
    `decode_residuals`). The yaw residual is wrapped to [-pi, pi)."""
    diag = rois[..., 3:5].norm(dim=-1, keepdim=True)
    local = rotate_points_yaw(boxes[..., :3] - rois[..., :3], -rois[..., 6])
    centre = torch.cat([local[..., :2] / diag, local[..., 2:] / rois[..., 5:6]], dim=-1)
    size = torch.log(boxes[..., 3:6] / rois[..., 3:6])
    yaw = wrap_angle(boxes[..., 6:] - rois[..., 6:])
    return torch.cat([centre, size, yaw], dim=-1)


def decode_residuals(residuals: Tensor, rois: Tensor) -> Tensor:
    """Boxes [...,7] from residuals [...,7] and rois [...,7] (scene frame)."""
    diag = rois[..., 3:5].norm(dim=-1, keepdim=True)
    local = torch.cat([residuals[..., :2] * diag, residuals[..., 2:3] * rois[..., 5:6]], dim=-1)
    centre = rois[..., :3] + rotate_points_yaw(local, rois[..., 6])
    size = rois[..., 3:6] * torch.exp(residuals[..., 3:6].clamp(max=5.0))
    yaw = wrap_angle(rois[..., 6:] + residuals[..., 6:])
    return torch.cat([centre, size, yaw], dim=-1)


class RefinementNet(nn.Module):
    """Per-RoI point cloud -> RoI feature.

    forward(xyz [N,M,3] canonical, features [N,M,2+C]) -> [N,C'] with C' = global_channels[-1].
    """

    def __init__(
        self,
        seed_channels: int,
        npoints: Sequence[int] = (128, 32),
        radii: Sequence[float] = (0.2, 0.4),
        nsamples: Sequence[int] = (16, 16),
        sa_channels: Sequence[Sequence[int]] = ((128, 128, 128), (128, 128, 256)),
        global_channels: Sequence[int] = (256, 256, 512),
        xyz_channels: int = 128,
    ):
        super().__init__()
        if not len(npoints) == len(radii) == len(nsamples) == len(sa_channels):
            raise ValueError("refinement npoints, radii, nsamples and sa_channels must have the same length")
        self.xyz_up = SharedMLP((5, xyz_channels, xyz_channels))  # canonical xyz, score, depth
        self.merge = SharedMLP((xyz_channels + seed_channels, seed_channels))
        layers, width = [], seed_channels
        for npoint, radius, nsample, mlp in zip(npoints, radii, nsamples, sa_channels):
            layers.append(SetAbstraction(npoint, radius, nsample, width, mlp))
            width = mlp[-1]
        self.sa_layers = nn.ModuleList(layers)
        self.global_mlp = SharedMLP((3 + width, *global_channels))
        self.out_channels = global_channels[-1]

    def forward(self, xyz: Tensor, features: Tensor) -> Tensor:
        lifted = self.xyz_up(torch.cat([xyz, features[..., :2]], dim=-1))
        x = self.merge(torch.cat([lifted, features[..., 2:]], dim=-1))
        for sa in self.sa_layers:
            xyz, x, _ = sa(xyz, x)
        return self.global_mlp(torch.cat([xyz, x], dim=-1)).amax(dim=-2)


class Refinement(TensorDictModuleBase):
    """Reads (roi, points/point_features/boxes/mask/class_probs).

    Writes (roi, features) [B,R,C'], (proposal, confidence_logits) [B,R], (proposal,
    box_residuals) [B,R,7] (RoI frame), (proposal, boxes) [B,R,7] scene frame, (proposal,
    objectness) [B,R] (sigmoid confidence, 0 for padded RoIs) and (proposal, class_probs)
    [B,R,C] (stage one's, at the RoI's seed) for `eon.stages.postprocess.PostProcess`.
    """

    def __init__(self, net: RefinementNet, hidden: Sequence[int] = (256, 256)):
        super().__init__()
        self.net = net
        self.confidence = nn.Sequential(SharedMLP((net.out_channels, *hidden)), nn.Linear(hidden[-1], 1))
        self.regression = nn.Sequential(SharedMLP((net.out_channels, *hidden)), nn.Linear(hidden[-1], 7))
        self.in_keys = [("roi", k) for k in ("points", "point_features", "boxes", "mask", "class_probs")]
        self.out_keys = [("roi", "features")] + [
            ("proposal", k) for k in ("confidence_logits", "box_residuals", "boxes", "objectness", "class_probs")
        ]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        points, point_features = td["roi", "points"], td["roi", "point_features"]
        batch, num_rois = points.shape[:2]
        features = self.net(points.flatten(0, 1), point_features.flatten(0, 1)).reshape(batch, num_rois, -1)
        confidence = self.confidence(features).squeeze(-1)
        residuals = self.regression(features)
        rois = td["roi", "boxes"]
        td.set(("roi", "features"), features)
        td.set(("proposal", "confidence_logits"), confidence)
        td.set(("proposal", "box_residuals"), residuals)
        td.set(("proposal", "boxes"), decode_residuals(residuals.detach(), rois))
        td.set(("proposal", "objectness"), torch.sigmoid(confidence.detach()) * td["roi", "mask"])
        td.set(("proposal", "class_probs"), td["roi", "class_probs"])
        return td
