"""Per-scene transforms: callables ``TensorDict -> TensorDict`` on one scene (eon.data.schema).

Each transform returns a new scene (or its input, when it draws "no change") and never modifies
its input. Geometric transforms move points and gt boxes together, so every foreground point
stays inside its (transformed) box; transforms that change the point count index ``points``,
``point_features`` and ``instance`` together. Random transforms draw from their own ``torch.Generator`` (seeded by ``seed``; with
``seed=None`` they use torch's global generator).

Apply ``HeightFeature`` after the geometric augmentations (it reads z once), and
``ResamplePoints`` before ``collate_scenes``, which needs equal point counts.
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import torch
from tensordict import TensorDict
from torch import Tensor

from eon.export_runner import resample_index
from eon.geometry.group import rotate_points_yaw, wrap_angle

PER_POINT_KEYS = ("points", "point_features", "instance")


def _generator(seed: int | None) -> torch.Generator | None:
    return None if seed is None else torch.Generator().manual_seed(int(seed))


def _uniform(generator, low: float, high: float, size=()) -> Tensor:
    return low + (high - low) * torch.rand(size, generator=generator)


def _source(td: TensorDict) -> str:
    return f"scene {int(td['scene_index'])}" if "scene_index" in td.keys() else "scene"


def _with(td: TensorDict, points: Tensor | None = None, boxes: Tensor | None = None) -> TensorDict:
    """A shallow copy of ``td`` with new points and/or gt boxes."""
    out = td.clone(recurse=False)
    out["gt"] = td["gt"].clone(recurse=False)
    if points is not None:
        out["points"] = points
    if boxes is not None:
        out["gt", "boxes"] = boxes
    return out


class Compose:
    """Apply ``transforms`` in order."""

    def __init__(self, transforms: Sequence[Callable[[TensorDict], TensorDict]]):
        self.transforms = list(transforms)

    def __call__(self, td: TensorDict) -> TensorDict:
        for transform in self.transforms:
            td = transform(td)
        return td

    def __repr__(self) -> str:
        return f"Compose({self.transforms!r})"


class ResamplePoints:
    """Random subset of ``num_points`` points without replacement. A scene with fewer points keeps
    all of them plus random repeats (``allow_upsample=True``) or raises ValueError.

    ground_share: None draws uniformly; a fraction f draws at most ``f * num_points`` of the points
    near the ground (`ground_points`) and the rest from the others (topped up with ground points
    when there are too few): a LiDAR scan is mostly road, and a uniform draw of a few thousand of
    its points leaves a pedestrian a handful.
    """

    def __init__(self, num_points: int, allow_upsample: bool = True, seed: int | None = None,
                 ground_share: float | None = None):
        if num_points < 1:
            raise ValueError(f"ResamplePoints: num_points must be >= 1, got {num_points}")
        if ground_share is not None and not 0.0 <= ground_share <= 1.0:
            raise ValueError(f"ResamplePoints: ground_share must be in [0, 1] or None, got {ground_share}")
        self.num_points, self.allow_upsample, self.ground_share = int(num_points), allow_upsample, ground_share
        self.generator = _generator(seed)

    def __call__(self, td: TensorDict) -> TensorDict:
        total = td["points"].shape[0]
        if total == 0:
            raise ValueError(f"ResamplePoints: {_source(td)} has an empty point cloud")
        if total < self.num_points and not self.allow_upsample:
            raise ValueError(
                f"ResamplePoints: {_source(td)} has {total} points, fewer than the {self.num_points} "
                "requested (pass allow_upsample=True to repeat points)"
            )
        if self.ground_share is None or total <= self.num_points:
            index = resample_index(total, self.num_points, self.generator)  # what `eon export`'s runner draws
        else:
            index = self._ground_aware_index(td["points"])
        out = td.clone(recurse=False)
        for key in PER_POINT_KEYS:
            out[key] = td[key][index]
        return out

    def _ground_aware_index(self, points: Tensor) -> Tensor:
        ground = ground_points(points)
        on, off = torch.nonzero(ground).flatten(), torch.nonzero(~ground).flatten()
        num_off = min(len(off), self.num_points - min(len(on), int(self.ground_share * self.num_points)))
        pick_off = off[torch.randperm(len(off), generator=self.generator)[:num_off]]
        pick_on = on[torch.randperm(len(on), generator=self.generator)[: self.num_points - num_off]]
        index = torch.cat([pick_off, pick_on])
        return index[torch.randperm(len(index), generator=self.generator)]


def ground_points(points: Tensor, cell: float = 2.0, height: float = 0.2) -> Tensor:
    """bool [P]: the points [P,3] within ``height`` m above the lowest point of their ``cell`` x
    ``cell`` m bird's-eye cell (a grid through the origin): the ground of a LiDAR scan, found
    without labels (a cell with no ground seen has its lowest object points counted instead). A
    quarter turn about +z maps the grid onto itself, so the split turns with the scene."""
    ij = torch.floor(points[:, :2] / cell).long()
    _, cell_of = torch.unique(ij, dim=0, return_inverse=True)
    lowest = torch.full((int(cell_of.max()) + 1,), float("inf"), dtype=points.dtype)
    lowest = lowest.scatter_reduce(0, cell_of, points[:, 2], reduce="amin")
    return points[:, 2] < lowest[cell_of] + height


class HeightFeature:
    """Append the height above the floor, ``z - floor``, to ``point_features`` ([P,F] -> [P,F+1]).

    The floor is the 1st percentile of z (VoteNet's convention), robust to a few stray points.
    """

    def __init__(self, floor_percentile: float = 1.0):
        self.quantile = floor_percentile / 100.0

    def __call__(self, td: TensorDict) -> TensorDict:
        z = td["points"][:, 2]
        if z.numel() == 0:
            raise ValueError(f"HeightFeature: {_source(td)} has an empty point cloud")
        floor = torch.quantile(z, self.quantile)
        out = td.clone(recurse=False)
        out["point_features"] = torch.cat([td["point_features"], (z - floor).unsqueeze(-1)], dim=-1)
        return out


class RandomFlip:
    """With probability ``p``, mirror the scene: ``axis="x"`` (indoor default) in the YZ plane,
    x -> -x, yaw -> pi - yaw; ``axis="y"`` (lidar, x forward) in the XZ plane, y -> -y, yaw -> -yaw."""

    def __init__(self, p: float = 0.5, seed: int | None = None, axis: str = "x"):
        if axis not in ("x", "y"):
            raise ValueError(f"RandomFlip: axis must be 'x' or 'y', got {axis!r}")
        self.p, self.axis = p, axis
        self.generator = _generator(seed)

    def __call__(self, td: TensorDict) -> TensorDict:
        if float(torch.rand((), generator=self.generator)) >= self.p:
            return td
        column = 0 if self.axis == "x" else 1
        points = td["points"].clone()
        points[:, column] = -points[:, column]
        boxes = td["gt", "boxes"].clone()
        boxes[:, column] = -boxes[:, column]
        boxes[:, 6] = wrap_angle(math.pi - boxes[:, 6] if self.axis == "x" else -boxes[:, 6])
        return _with(td, points, boxes)


class RandomYawRotation:
    """Rotate the whole scene (points and boxes) about +z through the origin by an angle
    uniform in [-max_angle, max_angle]."""

    def __init__(self, max_angle: float = math.pi, seed: int | None = None):
        self.max_angle = float(max_angle)
        self.generator = _generator(seed)

    def __call__(self, td: TensorDict) -> TensorDict:
        return rotate_scene_yaw(td, _uniform(self.generator, -self.max_angle, self.max_angle))


def rotate_scene_yaw(td: TensorDict, angle) -> TensorDict:
    """The scene (points and gt boxes) rotated by ``angle`` (radians, a float or 0-d tensor)
    about +z through the origin."""
    angle = torch.as_tensor(angle, dtype=td["points"].dtype)
    boxes = td["gt", "boxes"]
    centre = rotate_points_yaw(boxes[:, :3], angle)
    yaw = wrap_angle(boxes[:, 6:] + angle)
    return _with(td, rotate_points_yaw(td["points"], angle), torch.cat([centre, boxes[:, 3:6], yaw], dim=1))


class RandomScale:
    """Scale the scene about the origin by a factor uniform in [low, high] (points, box centres
    and sizes)."""

    def __init__(self, low: float = 0.9, high: float = 1.1, seed: int | None = None):
        if not 0 < low <= high:
            raise ValueError(f"RandomScale: need 0 < low <= high, got {low}, {high}")
        self.low, self.high = float(low), float(high)
        self.generator = _generator(seed)

    def __call__(self, td: TensorDict) -> TensorDict:
        scale = _uniform(self.generator, self.low, self.high)
        boxes = td["gt", "boxes"]
        return _with(td, td["points"] * scale, torch.cat([boxes[:, :6] * scale, boxes[:, 6:]], dim=1))


class ObjectRotationAugmentation:
    """The paper's ObjAug: turn every object by its own random angle in [-max_angle, max_angle]
    about its box's vertical axis through the box centre (its points and its box yaw); background
    points stay where they are."""

    def __init__(self, max_angle: float = math.pi, seed: int | None = None):
        self.max_angle = float(max_angle)
        self.generator = _generator(seed)

    def __call__(self, td: TensorDict) -> TensorDict:
        boxes, instance = td["gt", "boxes"], td["instance"]
        if boxes.shape[0] == 0:
            return td
        angles = _uniform(self.generator, -self.max_angle, self.max_angle, (boxes.shape[0],))
        foreground = instance >= 0
        owner = instance[foreground]
        centre = boxes[owner, :3]
        points = td["points"].clone()
        points[foreground] = rotate_points_yaw(points[foreground] - centre, angles[owner]) + centre
        new_boxes = torch.cat([boxes[:, :6], wrap_angle(boxes[:, 6:] + angles[:, None])], dim=1)
        return _with(td, points, new_boxes)


class DropFeatures:
    """Drop the input ``point_features`` ([P,F] -> [P,0]), e.g. RGB for a geometry-only model."""

    def __call__(self, td: TensorDict) -> TensorDict:
        out = td.clone(recurse=False)
        out["point_features"] = td["point_features"][:, :0]
        return out
