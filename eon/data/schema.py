"""The per-scene TensorDict: one dataset item (docs/ARCHITECTURE.md, "Scenes").

| key | shape | dtype |
|---|---|---|
| ``points`` | [P,3] | float32, scene frame (z up) |
| ``point_features`` | [P,F] | float32, F may be 0 |
| ``instance`` | [P] | long, index into the gt boxes, -1 = background |
| (``gt``,``boxes``) | [K,7] | float32, tight amodal (cx, cy, cz, dx, dy, dz, yaw) |
| (``gt``,``labels``) | [K] | long class index |
| (``gt``,``symmetry``) | [K] | long Scan2CAD symmetry code |
| ``scene_index`` | [] | long |
"""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torch import Tensor

from eon.data.classes import SCAN2CAD_CLASSES, SYMMETRY_INFINITE
from eon.geometry.boxes import validate_boxes
from eon.geometry.group import wrap_angle


def make_scene(
    points,
    point_features=None,
    instance=None,
    gt_boxes=None,
    gt_labels=None,
    gt_symmetry=None,
    scene_index: int = 0,
    source: str = "<scene>",
    num_classes: int = len(SCAN2CAD_CLASSES),
    validate: bool = True,
) -> TensorDict:
    """Build (and by default validate) one scene TensorDict with ``batch_size=[]``.

    Accepts tensors or array-likes. ``point_features=None`` gives [P,0]; ``instance=None`` marks
    every point background; missing gt gives K = 0 objects; ``gt_symmetry=None`` gives code 0.
    Box yaws are wrapped to [-pi, pi). ``source`` (a file name or dataset item) is named in every error message.
    """
    points = _as(points, torch.float32, "points", source)
    if points.ndim != 2 or points.shape[-1] != 3:
        raise ValueError(f"{source}: points must have shape [P,3], got {list(points.shape)}")
    num_points = points.shape[0]
    if point_features is None:
        point_features = torch.zeros(num_points, 0)
    if instance is None:
        instance = torch.full((num_points,), -1, dtype=torch.long)
    if gt_boxes is None:
        gt_boxes = torch.zeros(0, 7)
    gt_boxes = _as(gt_boxes, torch.float32, "gt boxes", source)
    if gt_boxes.ndim == 2 and gt_boxes.shape[-1] == 7:
        gt_boxes = torch.cat([gt_boxes[:, :6], wrap_angle(gt_boxes[:, 6:])], dim=1)
    if gt_labels is None:
        gt_labels = torch.zeros(gt_boxes.shape[0], dtype=torch.long)
    if gt_symmetry is None:
        gt_symmetry = torch.zeros(gt_boxes.shape[0], dtype=torch.long)
    td = TensorDict(
        {
            "points": points,
            "point_features": _as(point_features, torch.float32, "point_features", source),
            "instance": _as(instance, torch.long, "instance", source),
            "gt": TensorDict(
                {
                    "boxes": gt_boxes,
                    "labels": _as(gt_labels, torch.long, "gt labels", source),
                    "symmetry": _as(gt_symmetry, torch.long, "gt symmetry", source),
                },
                batch_size=[],
            ),
            "scene_index": torch.tensor(int(scene_index), dtype=torch.long),
        },
        batch_size=[],
    )
    if validate:
        validate_scene(td, source, num_classes)
    return td


def validate_scene(td: TensorDict, source: str = "<scene>", num_classes: int = len(SCAN2CAD_CLASSES)) -> None:
    """Raise ValueError naming ``source`` and the problem if ``td`` breaks the scene schema."""
    for key in ("points", "point_features", "instance", ("gt", "boxes"), ("gt", "labels"), ("gt", "symmetry")):
        if key not in td.keys(include_nested=True):
            raise ValueError(f"{source}: scene is missing key {key!r}")
    points, features, instance = td["points"], td["point_features"], td["instance"]
    boxes, labels, symmetry = td["gt", "boxes"], td["gt", "labels"], td["gt", "symmetry"]

    if points.ndim != 2 or points.shape[-1] != 3:
        raise ValueError(f"{source}: points must have shape [P,3], got {list(points.shape)}")
    num_points = points.shape[0]
    if num_points == 0:
        raise ValueError(f"{source}: empty point cloud (0 points)")
    if not torch.isfinite(points).all():
        bad = int((~torch.isfinite(points).all(-1)).sum())
        raise ValueError(f"{source}: {bad} of {num_points} points have NaN/inf coordinates")
    if features.ndim != 2 or features.shape[0] != num_points:
        raise ValueError(f"{source}: point_features must have shape [P={num_points},F], got {list(features.shape)}")
    if not torch.isfinite(features).all():
        raise ValueError(f"{source}: point_features contain NaN/inf")
    if instance.shape != (num_points,) or instance.dtype != torch.long:
        raise ValueError(
            f"{source}: instance must be a long tensor of shape [P={num_points}], "
            f"got {instance.dtype} {list(instance.shape)}"
        )

    if boxes.ndim != 2 or boxes.shape[-1] != 7:
        raise ValueError(f"{source}: gt boxes must have shape [K,7], got {list(boxes.shape)}")
    num_boxes = boxes.shape[0]
    validate_boxes(boxes, source)
    for name, value in (("labels", labels), ("symmetry", symmetry)):
        if value.shape != (num_boxes,) or value.dtype != torch.long:
            raise ValueError(
                f"{source}: gt {name} must be a long tensor of shape [K={num_boxes}], got {value.dtype} {list(value.shape)}"
            )
    if num_points and (instance.min() < -1 or instance.max() >= num_boxes):
        raise ValueError(
            f"{source}: instance ids must be in [-1, {num_boxes - 1}] (K={num_boxes} boxes), "
            f"got range [{int(instance.min())}, {int(instance.max())}]"
        )
    if num_boxes and (labels.min() < 0 or labels.max() >= num_classes):
        raise ValueError(
            f"{source}: gt labels must be in [0, {num_classes - 1}], got range [{int(labels.min())}, {int(labels.max())}]"
        )
    if num_boxes and (symmetry.min() < 0 or symmetry.max() > SYMMETRY_INFINITE):
        raise ValueError(f"{source}: gt symmetry codes must be in [0, {SYMMETRY_INFINITE}], got {symmetry.tolist()}")


def _as(value, dtype: torch.dtype, name: str, source: str) -> Tensor:
    try:
        tensor = torch.as_tensor(value)
    except (TypeError, ValueError, RuntimeError) as err:
        raise ValueError(f"{source}: {name} is not convertible to a tensor ({err})") from None
    if dtype == torch.long and tensor.is_floating_point():
        if not torch.isfinite(tensor).all() or (tensor != tensor.round()).any():
            raise ValueError(f"{source}: {name} must be integers, got non-integer values")
    return tensor.to(dtype)
