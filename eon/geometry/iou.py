"""Exact IoU of yaw-rotated 3D boxes ``(cx, cy, cz, dx, dy, dz, yaw)``.

The bird's-eye intersection of two rotated rectangles is a convex polygon whose vertices are the
corners of each rectangle that lie inside the other one plus the crossings of their edges. We
collect all 24 candidates with a validity mask (fixed-size tensors, no per-pair Python loop), sort
the valid ones by angle around their mean and take the shoelace area. Duplicate candidates (shared
corners, touching edges) add zero area, so degenerate cases need no special handling. The 3D
intersection is that area times the overlap of the two height intervals.

Each pair is computed relative to the first box's center, which keeps float32 accurate for boxes
far from the origin (about 1e-6 in IoU; float64 agrees with shapely to 1e-14). Inputs are
validated (NaN/inf or sizes <= 0 raise ValueError).
"""

from __future__ import annotations

import torch
from torch import Tensor

from eon.geometry.boxes import validate_boxes
from eon.ops import tracing

# pairs per chunk: about a kilobyte of temporaries each, so ~64 MB (small chunks are cache-friendly)
_PAIRS_PER_CHUNK = 1 << 16

# CCW corner signs of a rectangle in its own frame (same order as boxes.box_corners' bottom face)
_RECT_SIGNS = ((1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0))


def box_iou_bev(a: Tensor, b: Tensor) -> Tensor:
    """Bird's-eye IoU. a [N,7], b [M,7] -> [N,M]; batched a [B,N,7], b [B,M,7] -> [B,N,M]."""
    inter = _pairwise(a, b, _intersection_area, use_height=False)
    area_a = (a[..., 3] * a[..., 4])[..., :, None]
    area_b = (b[..., 3] * b[..., 4])[..., None, :]
    return _ratio(inter, area_a + area_b - inter)


def box_iou_3d(a: Tensor, b: Tensor) -> Tensor:
    """3D IoU. a [N,7], b [M,7] -> [N,M]; batched a [B,N,7], b [B,M,7] -> [B,N,M]."""
    inter = box_intersection_3d(a, b)
    vol_a = a[..., 3:6].prod(dim=-1)[..., :, None]
    vol_b = b[..., 3:6].prod(dim=-1)[..., None, :]
    return _ratio(inter, vol_a + vol_b - inter)


def box_intersection_3d(a: Tensor, b: Tensor) -> Tensor:
    """Intersection volume. a [N,7], b [M,7] -> [N,M]; batched [B,N,7], [B,M,7] -> [B,N,M]."""
    return _pairwise(a, b, _intersection_volume, use_height=True)


def _ratio(inter: Tensor, union: Tensor) -> Tensor:
    return (inter / union.clamp_min(torch.finfo(inter.dtype).tiny)).clamp(0.0, 1.0)


def _pairwise(a: Tensor, b: Tensor, pair_fn, use_height: bool) -> Tensor:
    """Apply ``pair_fn(a [K,7], b [K,7]) -> [K]`` to all pairs that can intersect; others get 0.

    Pairs whose bird's-eye bounding circles (or, with ``use_height``, height intervals) are
    disjoint are skipped (most pairs in a real scene; while `tracing`, computed and set to 0);
    the work is chunked over the rows of ``a``.
    """
    validate_boxes(a, source="IoU input a")
    validate_boxes(b, source="IoU input b")
    if a.dim() not in (2, 3) or a.dim() != b.dim() or a.shape[:-2] != b.shape[:-2]:
        raise ValueError(f"boxes must be [N,7],[M,7] or [B,N,7],[B,M,7], got {list(a.shape)} and {list(b.shape)}")
    if a.dtype != b.dtype:
        raise ValueError(f"a and b must have the same dtype, got {a.dtype} and {b.dtype}")
    out = a.new_zeros((*a.shape[:-1], b.shape[-2]))
    rows = max(_PAIRS_PER_CHUNK // max(b.shape[:-1].numel(), 1), 1)
    b_all = b[..., None, :, :]  # [...,1,M,7]
    for start in range(0, a.shape[-2], rows):
        a_chunk = a[..., start : start + rows, None, :]  # [...,n,1,7]
        mask = _may_intersect(a_chunk, b_all, use_height)  # [...,n,M]
        a_pairs, b_pairs = torch.broadcast_tensors(a_chunk, b_all)  # [...,n,M,7] views, no copy
        if tracing():  # fixed shapes: every pair, the same values where they may intersect
            out[..., start : start + rows, :] = torch.where(mask, pair_fn(a_pairs, b_pairs), 0.0)
        else:
            out[..., start : start + rows, :][mask] = pair_fn(a_pairs[mask], b_pairs[mask])
    return out


def _may_intersect(a: Tensor, b: Tensor, use_height: bool) -> Tensor:
    """Broadcast a [...,7] against b [...,7] -> bool [...], True where the bird's-eye bounding
    circles (and, with ``use_height``, the height intervals) of a and b overlap."""
    radius = 0.5 * (a[..., 3:5].norm(dim=-1) + b[..., 3:5].norm(dim=-1))
    close = (a[..., :2] - b[..., :2]).square().sum(dim=-1) <= (radius * (1 + 1e-3)).square()
    if not use_height:
        return close
    return close & ((a[..., 2] - b[..., 2]).abs() < 0.5 * (a[..., 5] + b[..., 5]))


def _intersection_volume(a: Tensor, b: Tensor) -> Tensor:
    """Broadcast a [...,7] against b [...,7] -> intersection volume [...]."""
    dz = b[..., 2] - a[..., 2]  # heights relative to a's center, like the bird's-eye part
    top = torch.minimum(0.5 * a[..., 5], dz + 0.5 * b[..., 5])
    bottom = torch.maximum(-0.5 * a[..., 5], dz - 0.5 * b[..., 5])
    return _intersection_area(a, b) * (top - bottom).clamp_min(0.0)


def _rect_corners(center: Tensor, half: Tensor, yaw: Tensor) -> Tensor:
    """[...,2],[...,2],[...] -> [...,4,2] CCW corners of a rotated rectangle."""
    signs = torch.tensor(_RECT_SIGNS, dtype=half.dtype, device=half.device)
    local = signs * half[..., None, :]
    c, s = torch.cos(yaw)[..., None], torch.sin(yaw)[..., None]
    x, y = local[..., 0], local[..., 1]
    return torch.stack([c * x - s * y, s * x + c * y], dim=-1) + center[..., None, :]


def _inside_rect(points: Tensor, center: Tensor, half: Tensor, yaw: Tensor, tol: Tensor) -> Tensor:
    """points [...,V,2] -> bool [...,V], inside the rectangle (boundary included up to ``tol``)."""
    offset = points - center[..., None, :]
    c, s = torch.cos(yaw)[..., None], torch.sin(yaw)[..., None]
    local_x = c * offset[..., 0] + s * offset[..., 1]
    local_y = -s * offset[..., 0] + c * offset[..., 1]
    return (local_x.abs() <= half[..., None, 0] + tol) & (local_y.abs() <= half[..., None, 1] + tol)


def _cross(u: Tensor, v: Tensor) -> Tensor:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _intersection_area(a: Tensor, b: Tensor) -> Tensor:
    """Broadcast a [...,7] against b [...,7] -> bird's-eye intersection area [...]."""
    origin = a[..., :2]
    center_a, center_b = torch.zeros_like(origin), b[..., :2] - origin
    half_a, half_b = 0.5 * a[..., 3:5], 0.5 * b[..., 3:5]
    yaw_a, yaw_b = a[..., 6], b[..., 6]
    corners_a = _rect_corners(center_a, half_a, yaw_a)  # [...,4,2]
    corners_b = _rect_corners(center_b, half_b, yaw_b)

    # relative tolerance: a few ulps of the problem's length scale
    scale = torch.maximum(half_a.amax(dim=-1), half_b.amax(dim=-1)) + center_b.abs().amax(dim=-1)
    tol = (4 * torch.finfo(a.dtype).eps) * scale  # [...]
    a_in_b = _inside_rect(corners_a, center_b, half_b, yaw_b, tol[..., None])
    b_in_a = _inside_rect(corners_b, center_a, half_a, yaw_a, tol[..., None])

    # crossings of edge i of a (p + t r) with edge j of b (q + u s), t, u in [0, 1]
    p, r = corners_a[..., :, None, :], (corners_a.roll(-1, dims=-2) - corners_a)[..., :, None, :]
    q, s = corners_b[..., None, :, :], (corners_b.roll(-1, dims=-2) - corners_b)[..., None, :, :]
    denom = _cross(r, s)  # [...,4,4]
    parallel = denom.abs() <= torch.finfo(a.dtype).eps * (r.square().sum(-1) * s.square().sum(-1)).sqrt()
    safe = torch.where(parallel, torch.ones_like(denom), denom)
    t = _cross(q - p, s) / safe
    u = _cross(q - p, r) / safe
    slack = 4 * torch.finfo(a.dtype).eps
    crossing = ~parallel & (t >= -slack) & (t <= 1 + slack) & (u >= -slack) & (u <= 1 + slack)
    crossing_points = p + t[..., None].clamp(0.0, 1.0) * r  # [...,4,4,2]

    points = torch.cat([corners_a, corners_b, crossing_points.flatten(-3, -2)], dim=-2)  # [...,24,2]
    valid = torch.cat([a_in_b, b_in_a, crossing.flatten(-2)], dim=-1)  # [...,24]
    return _convex_area(points, valid)


def _convex_area(points: Tensor, valid: Tensor) -> Tensor:
    """Area of the convex hull of the valid points [...,V,2] given all lie on its boundary."""
    weight = valid.to(points.dtype)
    count = weight.sum(dim=-1, keepdim=True)
    mean = (points * weight[..., None]).sum(dim=-2) / count.clamp_min(1.0)
    rel = points - mean[..., None, :]
    angle = torch.atan2(rel[..., 1], rel[..., 0])
    angle = torch.where(valid, angle, torch.full_like(angle, 10.0))  # invalid ones sort last
    order = angle.argsort(dim=-1)
    rel = rel.gather(-2, order[..., None].expand_as(rel))
    valid = valid.gather(-1, order)
    # invalid slots repeat the first vertex, so they close the polygon and add zero area
    rel = torch.where(valid[..., None], rel, rel[..., :1, :])
    area = 0.5 * _cross(rel, rel.roll(-1, dims=-2)).sum(dim=-1)
    return area.clamp_min(0.0)
