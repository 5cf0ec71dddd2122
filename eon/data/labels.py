"""Per-point labels derived from ``instance`` and the gt boxes.

Works on one scene (instance [P], gt [K,...]) or a collated batch (instance [B,P], gt [B,K,...]);
``instance`` indexes the (padded) gt of its own scene, -1 = background. Background points get
class / orientation bin / symmetry -1 (an ``ignore_index``), yaw 0 and vote target 0.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict
from torch import Tensor

from eon.data.classes import SYMMETRY_FOUR_FOLD, SYMMETRY_INFINITE, SYMMETRY_TWO_FOLD
from eon.geometry.group import yaw_to_bin


def foreground_mask(instance: Tensor) -> Tensor:
    """bool [...,P]: the point belongs to an object."""
    return instance >= 0


def gather_per_point(values: Tensor, instance: Tensor, fill=0) -> Tensor:
    """values [...,K,*F] per box, instance long [...,P] -> [...,P,*F]; background gets ``fill``."""
    batch = instance.ndim - 1
    feature_shape = values.shape[batch + 1 :]
    foreground = instance >= 0
    if values.shape[batch] == 0:  # no boxes: every point must be background
        if foreground.any():
            raise ValueError("instance ids >= 0 but the scene has no gt boxes")
        return torch.full((*instance.shape, *feature_shape), fill, dtype=values.dtype, device=values.device)
    index = instance.clamp(min=0)
    flat = index.reshape(*index.shape, *([1] * len(feature_shape))).expand(*index.shape, *feature_shape)
    gathered = torch.gather(values, batch, flat)
    mask = foreground.reshape(*foreground.shape, *([1] * len(feature_shape)))
    return torch.where(mask, gathered, torch.full_like(gathered, fill))


def equivalent_bins(yaw: Tensor, symmetry: Tensor, num_rotations: int) -> Tensor:
    """bool [...,N]: the orientation bins equivalent to ``yaw`` under the object's symmetry.

    none: the bin of yaw; two-fold: bins of yaw and yaw + pi; four-fold: yaw + k*pi/2;
    infinite: every bin. A symmetric object's orientation loss is the minimum over these bins.
    """
    # number of equivalent yaws per point: none 1, two-fold 2, four-fold 4 (infinite: all bins below)
    folds = torch.ones_like(symmetry)
    folds = torch.where(symmetry == SYMMETRY_TWO_FOLD, 2, folds)
    folds = torch.where(symmetry == SYMMETRY_FOUR_FOLD, 4, folds)
    out = torch.zeros((*yaw.shape, num_rotations), dtype=torch.bool, device=yaw.device)
    for j in range(4):
        bins = yaw_to_bin(yaw + 2.0 * math.pi * j / folds, num_rotations)
        out |= torch.nn.functional.one_hot(bins, num_rotations).bool() & (j < folds).unsqueeze(-1)
    out |= (symmetry == SYMMETRY_INFINITE).unsqueeze(-1)
    return out


def point_labels(
    points: Tensor,
    instance: Tensor,
    gt_boxes: Tensor,
    gt_labels: Tensor,
    gt_symmetry: Tensor,
    num_rotations: int,
) -> TensorDict:
    """Per-point labels, a TensorDict with ``batch_size=instance.shape`` ([P] or [B,P]).

    points [...,P,3], instance long [...,P], gt_boxes [...,K,7], gt_labels / gt_symmetry long [...,K].
    Keys: ``foreground`` bool, ``label`` long (-1 bg), ``yaw`` (0 bg), ``symmetry`` long (-1 bg),
    ``orientation_bin`` long (-1 bg; ``yaw_to_bin(yaw, N)``), ``equivalent_bins`` bool [...,N]
    (all False bg), ``vote_target`` [...,3] = box centre - point (0 bg).
    """
    foreground = foreground_mask(instance)
    yaw = gather_per_point(gt_boxes[..., 6], instance, 0.0)
    symmetry = gather_per_point(gt_symmetry, instance, -1)
    centre = gather_per_point(gt_boxes[..., :3], instance, 0.0)
    bins = torch.where(foreground, yaw_to_bin(yaw, num_rotations), torch.full_like(instance, -1))
    equivalent = equivalent_bins(yaw, symmetry, num_rotations) & foreground.unsqueeze(-1)
    vote = torch.where(foreground.unsqueeze(-1), centre - points, torch.zeros_like(points))
    return TensorDict(
        {
            "foreground": foreground,
            "label": gather_per_point(gt_labels, instance, -1),
            "yaw": yaw,
            "symmetry": symmetry,
            "orientation_bin": bins,
            "equivalent_bins": equivalent,
            "vote_target": vote,
        },
        batch_size=instance.shape,
    )


def scene_point_labels(td: TensorDict, num_rotations: int) -> TensorDict:
    """`point_labels` of a scene or collated batch TensorDict (keys of eon.data.schema)."""
    return point_labels(
        td["points"], td["instance"], td["gt", "boxes"], td["gt", "labels"], td["gt", "symmetry"], num_rotations
    )
