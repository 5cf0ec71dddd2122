"""Oriented 3D boxes ``(cx, cy, cz, dx, dy, dz, yaw)``: corners, local frames, point membership.

Scene frame z up; ``(dx, dy, dz)`` are full sizes along the box's own axes and ``yaw`` turns the
box counter-clockwise about +z from the scene x axis (DESIGN.md).
"""

from __future__ import annotations

import torch
from torch import Tensor

from eon.ops import tracing

# Corner signs in the box frame, in units of half the size. Corners 0-3 are the bottom face
# (z = -dz/2), counter-clockwise seen from above, starting at (+x, +y); corners 4-7 are the top
# face in the same order, so corner i + 4 is directly above corner i.
_CORNER_SIGNS = (
    (1.0, 1.0, -1.0),
    (-1.0, 1.0, -1.0),
    (-1.0, -1.0, -1.0),
    (1.0, -1.0, -1.0),
    (1.0, 1.0, 1.0),
    (-1.0, 1.0, 1.0),
    (-1.0, -1.0, 1.0),
    (1.0, -1.0, 1.0),
)


def _check_box_shape(boxes: Tensor, name: str = "boxes") -> None:
    if not isinstance(boxes, Tensor):
        raise ValueError(f"{name} must be a torch.Tensor, got {type(boxes).__name__}")
    if boxes.dim() == 0 or boxes.shape[-1] != 7:
        raise ValueError(f"{name} must have shape [..., 7] (cx, cy, cz, dx, dy, dz, yaw), got {list(boxes.shape)}")


def validate_boxes(boxes: Tensor, source: str = "boxes") -> Tensor:
    """Check boxes [..., 7]: finite values and strictly positive sizes; returns ``boxes``.

    Raises ``ValueError`` naming ``source`` (e.g. a file name) and the index of the first bad box.
    """
    _check_box_shape(boxes, f"boxes from {source}")
    if boxes.numel() == 0 or tracing():  # a traced graph has no values to check
        return boxes
    bad_value = ~torch.isfinite(boxes).all(dim=-1)
    if bad_value.any():
        index = _first_index(bad_value)
        raise ValueError(f"{source}: box {index} has a NaN or infinite value: {boxes[index].tolist()}")
    bad_size = (boxes[..., 3:6] <= 0).any(dim=-1)
    if bad_size.any():
        index = _first_index(bad_size)
        raise ValueError(f"{source}: box {index} has a size <= 0: sizes {boxes[index][3:6].tolist()}")
    return boxes


def _first_index(mask: Tensor) -> int | tuple[int, ...]:
    """Index of the first True entry of ``mask`` (an int for 1-D masks, else a tuple)."""
    index = tuple(int(i) for i in torch.nonzero(mask)[0])
    return index[0] if len(index) == 1 else index


def box_corners(boxes: Tensor) -> Tensor:
    """[..., 7] -> [..., 8, 3] corners in the scene frame (order: see ``_CORNER_SIGNS``)."""
    _check_box_shape(boxes)
    signs = torch.tensor(_CORNER_SIGNS, dtype=boxes.dtype, device=boxes.device)  # [8,3]
    local = signs * (0.5 * boxes[..., None, 3:6])  # [...,8,3]
    yaw = boxes[..., 6:7]  # [...,1], broadcast over the 8 corners
    c, s = torch.cos(yaw), torch.sin(yaw)
    x, y = local[..., 0], local[..., 1]
    rotated = torch.stack([c * x - s * y, s * x + c * y, local[..., 2]], dim=-1)
    return rotated + boxes[..., None, :3]


def points_to_box_frame(points: Tensor, boxes: Tensor) -> Tensor:
    """Coordinates of every point in every box's frame (origin at the center, axes along the box).

    points [P,3], boxes [K,7] -> [P,K,3]; batched points [B,P,3], boxes [B,K,7] -> [B,P,K,3].
    """
    _check_points_and_boxes(points, boxes)
    offset = points[..., :, None, :] - boxes[..., None, :, :3]  # [...,P,K,3]
    yaw = boxes[..., None, :, 6]  # [...,1,K]
    c, s = torch.cos(yaw), torch.sin(yaw)
    x, y = offset[..., 0], offset[..., 1]
    # rotate by -yaw: the transpose of the box rotation
    return torch.stack([c * x + s * y, -s * x + c * y, offset[..., 2]], dim=-1)


def points_in_boxes(points: Tensor, boxes: Tensor, eps: float = 1e-6) -> Tensor:
    """bool mask, True where a point lies inside a box (faces included, ``eps`` slack).

    points [P,3], boxes [K,7] -> [P,K]; batched points [B,P,3], boxes [B,K,7] -> [B,P,K].
    """
    local = points_to_box_frame(points, boxes)
    half = 0.5 * boxes[..., None, :, 3:6]  # [...,1,K,3]
    return (local.abs() <= half + eps).all(dim=-1)


def _check_points_and_boxes(points: Tensor, boxes: Tensor) -> None:
    _check_box_shape(boxes)
    if not isinstance(points, Tensor) or points.dim() < 2 or points.shape[-1] != 3:
        shape = list(points.shape) if isinstance(points, Tensor) else type(points).__name__
        raise ValueError(f"points must have shape [P, 3] or [B, P, 3], got {shape}")
    if points.dim() != boxes.dim() or points.shape[:-2] != boxes.shape[:-2]:
        raise ValueError(
            f"points {list(points.shape)} and boxes {list(boxes.shape)} must be [P,3],[K,7] or [B,P,3],[B,K,7]"
        )
