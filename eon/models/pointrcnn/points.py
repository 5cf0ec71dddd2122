"""PointRCNN stage one (Shi et al. 2019): a box proposed from every seed point.

From a seed's invariant feature a head predicts, in the seed's own frame g~ (PointRCNN: g~ = 0,
the scene frame), bin-based localisation of its object's centre (x and y offsets in bins of
0.5 m within +-3 m, plus a residual in the chosen bin), the z offset, the heading (12 bins +
residual, `BoxCoder`), a size residual per class relative to the class mean size, and class
scores. `PointResumption` turns these into scene-frame boxes with EON's resumption map
    centre = point + R(g~) offset,   yaw = yaw_inv + angle(g~),   sizes unchanged.
Offsets are averaged over exactly tied orientations (as the votes are, see
`eon.stages.suspension`); a tied seed has no single yaw, so it is flagged (``has_frame`` False)
and never becomes a RoI.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor, nn

from eon.geometry.box_coder import BoxCoder
from eon.geometry.group import TWO_PI, group_matrices, wrap_angle
from eon.geometry.group import rotate_by_matrices
from eon.nn.mlp import SharedMLP

HEAD_KEYS = ("x_bin_logits", "x_residuals", "y_bin_logits", "y_residuals", "z_offset",
             "heading_logits", "heading_residuals", "size_residuals", "class_logits")


class BinCoder:
    """PointRCNN's bin-based coding of a centre offset along one axis.

    Offsets in [-scope, scope) fall in ``num_bins = 2 * scope / bin_size`` bins; the residual is
    the offset from the bin centre divided by ``bin_size`` (in [-0.5, 0.5)). Offsets outside the
    scope are clamped into the first / last bin for encoding (PointRCNN does the same).
    """

    def __init__(self, scope: float = 3.0, bin_size: float = 0.5):
        if not scope > 0 or not bin_size > 0:
            raise ValueError(f"bin coding needs scope > 0 and bin_size > 0, got {scope}, {bin_size}")
        num_bins = 2 * scope / bin_size
        if abs(num_bins - round(num_bins)) > 1e-6:
            raise ValueError(f"2 * scope ({2 * scope}) must be a multiple of bin_size ({bin_size})")
        self.scope, self.bin_size, self.num_bins = float(scope), float(bin_size), int(round(num_bins))

    def encode(self, offset: Tensor) -> tuple[Tensor, Tensor]:
        """offset [...] metres -> (bin long [...], normalised residual [...])."""
        shifted = (offset + self.scope).clamp(0.0, 2 * self.scope - 1e-4)
        bins = torch.floor(shifted / self.bin_size).long().clamp(0, self.num_bins - 1)
        residual = (shifted - (bins.to(offset.dtype) + 0.5) * self.bin_size) / self.bin_size
        return bins, residual

    def decode(self, bins: Tensor, residual: Tensor) -> Tensor:
        """(bin long [...], normalised residual [...]) -> offset [...] metres."""
        return (bins.to(residual.dtype) + 0.5 + residual) * self.bin_size - self.scope


class PointBoxHead(nn.Module):
    """features [B,S,C] -> dict of object-frame box parameters (shapes in `PointHead`)."""

    def __init__(self, in_channels: int, num_classes: int, num_loc_bins: int, num_heading_bins: int,
                 hidden: tuple[int, ...] = (128, 128)):
        super().__init__()
        nl, nh = num_loc_bins, num_heading_bins
        self.sizes = [nl, nl, nl, nl, 1, nh, nh, 3 * num_classes, num_classes]
        self.num_classes = num_classes
        self.mlp = nn.Sequential(SharedMLP((in_channels, *hidden)), nn.Linear(hidden[-1], sum(self.sizes)))

    def forward(self, features: Tensor) -> dict[str, Tensor]:
        parts = dict(zip(HEAD_KEYS, self.mlp(features).split(self.sizes, dim=-1)))
        parts["z_offset"] = parts["z_offset"].squeeze(-1)
        parts["size_residuals"] = parts["size_residuals"].reshape(*features.shape[:-1], self.num_classes, 3)
        return parts


class PointHead(TensorDictModuleBase):
    """Reads (seed, features) [B,S,C]. Writes under ``point`` (seed frame g~): x_bin_logits /
    x_residuals / y_bin_logits / y_residuals [B,S,NL], z_offset [B,S], heading_logits /
    heading_residuals [B,S,NH], size_residuals [B,S,C,3] (normalised by the class mean),
    class_logits [B,S,C]."""

    def __init__(self, head: PointBoxHead):
        super().__init__()
        self.head = head
        self.in_keys = [("seed", "features")]
        self.out_keys = [("point", k) for k in HEAD_KEYS]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        for key, value in self.head(td["seed", "features"]).items():
            td.set(("point", key), value)
        return td


def pick(values: Tensor, index: Tensor) -> Tensor:
    """values [...,N(,F)] at index long [...] along the N axis -> [...(,F)]."""
    if values.dim() == index.dim() + 1:
        return torch.gather(values, -1, index.unsqueeze(-1)).squeeze(-1)
    expanded = index[..., None, None].expand(*index.shape, 1, values.shape[-1])
    return torch.gather(values, -2, expanded).squeeze(-2)


class PointResumption(TensorDictModuleBase):
    """Stage-one boxes in the scene frame.

    Reads (seed, xyz), (seed, orientation_weights) [B,S,G], (seed, foreground_logits) and the
    (point, ...) head outputs. Writes (point, boxes) [B,S,7] scene frame (arg-max bins, classes),
    (point, scores) [B,S] foreground probability, (point, class_probs) [B,S,C], (point, labels)
    long [B,S], (point, has_frame) bool [B,S] (False for exactly tied orientations).
    """

    def __init__(self, loc_coder: BinCoder, box_coder: BoxCoder, num_rotations: int):
        super().__init__()
        self.loc_coder = loc_coder
        self.box_coder = box_coder
        self.num_rotations = num_rotations
        self.register_buffer("rotations", group_matrices(num_rotations), persistent=False)
        self.in_keys = [("seed", "xyz"), ("seed", "orientation_weights"), ("seed", "foreground_logits")] + [
            ("point", k) for k in HEAD_KEYS
        ]
        self.out_keys = [("point", k) for k in ("boxes", "scores", "class_probs", "labels", "has_frame")]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        p = td["point"]
        planar = []
        for name in ("x", "y"):
            bins = p[f"{name}_bin_logits"].argmax(-1)
            planar.append(self.loc_coder.decode(bins, pick(p[f"{name}_residuals"], bins)))
        offset = torch.stack([*planar, p["z_offset"]], dim=-1)  # seed frame [B,S,3]
        weights = td["seed", "orientation_weights"].to(offset.dtype)  # [B,S,G]
        rotated = rotate_by_matrices(self.rotations.to(offset.dtype), offset.unsqueeze(-2))  # [B,S,G,3]
        centre = td["seed", "xyz"] + (weights.unsqueeze(-1) * rotated).sum(dim=-2)

        heading_bin = p["heading_logits"].argmax(-1)
        yaw_inv = self.box_coder.decode_heading(heading_bin, pick(p["heading_residuals"], heading_bin))
        orientation = weights.argmax(dim=-1)
        yaw = wrap_angle(yaw_inv + orientation.to(offset.dtype) * (TWO_PI / self.num_rotations))

        class_probs = torch.softmax(p["class_logits"], dim=-1)
        labels = class_probs.argmax(dim=-1)
        # an untrained head can decode non-positive sizes; boxes must stay valid for IoU/NMS
        size = self.box_coder.decode_size(labels, pick(p["size_residuals"], labels)).clamp_min(1e-3)

        td.set(("point", "boxes"), torch.cat([centre, size, yaw.unsqueeze(-1)], dim=-1))
        td.set(("point", "scores"), torch.sigmoid(td["seed", "foreground_logits"]))
        td.set(("point", "class_probs"), class_probs)
        td.set(("point", "labels"), labels)
        td.set(("point", "has_frame"), weights.amax(dim=-1) == 1.0)
        return td

