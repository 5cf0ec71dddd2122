"""The cyclic yaw group C_N and rotations about +z.

Element k of C_N is the rotation by ``2*pi*k/N`` counter-clockwise about +z (scene frame: z up,
right-handed). Matrices are exact where exact values exist (multiples of 90 degrees have entries in
{-1, 0, 1}), so rotating a scene by an element of C_4 is bitwise a permutation/negation of its
coordinates, and distance-based ops (FPS, ball query, k-NN) pick the same indices on it.

Equivariance contract (DESIGN.md): rotating the scene by g_m shifts an equivariant feature's
group axis by m, ``f'[..., k] = f[..., (k - m) % N]`` == ``torch.roll(f, m, dims=-1)``.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

TWO_PI = 2.0 * math.pi


def wrap_angle(angle: Tensor) -> Tensor:
    """Wrap angles to [-pi, pi)."""
    wrapped = torch.remainder(angle + math.pi, TWO_PI) - math.pi
    # remainder can round up to exactly 2*pi for tiny negative inputs; keep the interval half-open
    return torch.where(wrapped >= math.pi, wrapped - TWO_PI, wrapped)


def _exact_cos_sin(k: int, n: int) -> tuple[float, float]:
    """cos/sin of 2*pi*k/n, exact for multiples of 90 degrees."""
    k = k % n
    if (4 * k) % n == 0:
        quarter = (4 * k) // n
        return [(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)][quarter]
    angle = TWO_PI * k / n
    return math.cos(angle), math.sin(angle)


def group_angles(num_rotations: int, dtype: torch.dtype = torch.float32, device=None) -> Tensor:
    """[N] the yaw of every group element, ``2*pi*k/N``."""
    _check_order(num_rotations)
    return torch.tensor([TWO_PI * k / num_rotations for k in range(num_rotations)], dtype=dtype, device=device)


def group_matrices(num_rotations: int, dtype: torch.dtype = torch.float32, device=None) -> Tensor:
    """[N,3,3] rotation matrices of C_N about +z, exact where exact values exist."""
    _check_order(num_rotations)
    mats = []
    for k in range(num_rotations):
        c, s = _exact_cos_sin(k, num_rotations)
        mats.append([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return torch.tensor(mats, dtype=dtype, device=device)


def group_matrices_2d(num_rotations: int, dtype: torch.dtype = torch.float32, device=None) -> Tensor:
    """[N,2,2] the bird's-eye part of `group_matrices`."""
    return group_matrices(num_rotations, dtype, device)[:, :2, :2].contiguous()


def yaw_matrix(yaw: Tensor) -> Tensor:
    """[...,3,3] rotation about +z by ``yaw`` [...] (radians, counter-clockwise)."""
    c, s = torch.cos(yaw), torch.sin(yaw)
    zero, one = torch.zeros_like(yaw), torch.ones_like(yaw)
    return torch.stack([c, -s, zero, s, c, zero, zero, zero, one], dim=-1).reshape(*yaw.shape, 3, 3)


def rotate_points_yaw(points: Tensor, yaw: Tensor) -> Tensor:
    """Rotate points [...,3] about +z by ``yaw`` (broadcast against points[..., 0])."""
    c, s = torch.cos(yaw), torch.sin(yaw)
    x, y = points[..., 0], points[..., 1]
    return torch.stack([c * x - s * y, s * x + c * y, points[..., 2]], dim=-1)


def rotate_points_by_element(points: Tensor, k: int, num_rotations: int) -> Tensor:
    """Rotate points [...,3] by group element k of C_N (exact for multiples of 90 degrees)."""
    c, s = _exact_cos_sin(k, num_rotations)
    x, y = points[..., 0], points[..., 1]
    if (4 * (k % num_rotations)) % num_rotations == 0:
        # exact: only permutation and negation of coordinates, no arithmetic rounding
        if c != 0.0:
            new_x, new_y = (x, y) if c == 1.0 else (-x, -y)
        else:
            new_x, new_y = (-y, x) if s == 1.0 else (y, -x)
        return torch.stack([new_x, new_y, points[..., 2]], dim=-1)
    return torch.stack([c * x - s * y, s * x + c * y, points[..., 2]], dim=-1)


def rotate_boxes_by_element(boxes: Tensor, k: int, num_rotations: int) -> Tensor:
    """Rotate boxes [...,7] ``(cx,cy,cz,dx,dy,dz,yaw)`` by group element k: center rotated, yaw + 2*pi*k/N."""
    center = rotate_points_by_element(boxes[..., :3], k, num_rotations)
    yaw = wrap_angle(boxes[..., 6] + TWO_PI * k / num_rotations)
    return torch.cat([center, boxes[..., 3:6], yaw.unsqueeze(-1)], dim=-1)


def yaw_to_bin(yaw: Tensor, num_rotations: int) -> Tensor:
    """Orientation label of a yaw: ``round(yaw / (2*pi/N)) mod N`` (long, same shape)."""
    _check_order(num_rotations)
    return torch.remainder(torch.round(yaw / (TWO_PI / num_rotations)).long(), num_rotations)


def shift_group_axis(features: Tensor, k: int) -> Tensor:
    """The group action on an equivariant feature [..., N]: ``f'[..., j] = f[..., (j - k) % N]``."""
    return torch.roll(features, shifts=k, dims=-1)


def _check_order(num_rotations: int) -> None:
    if not isinstance(num_rotations, int) or num_rotations < 1:
        raise ValueError(f"num_rotations must be a positive integer, got {num_rotations!r}")


def rotate_by_matrices(rotation: Tensor, vectors: Tensor) -> Tensor:
    """rotation [...,3,3] applied to vectors [...,3] (elementwise products and sums, no matmul, so
    exact rotation matrices give exact results)."""
    return (rotation * vectors.unsqueeze(-2)).sum(dim=-1)
