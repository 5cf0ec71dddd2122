"""Input validation, the shared squared-distance formula and the choice of backend for eon.ops."""

from __future__ import annotations

import torch
from torch import Tensor

from .tracing import tracing

BACKENDS = ("auto", "torch", "fast")


def check_cloud(x: Tensor, name: str, allow_empty: bool = False) -> None:
    """Raise ValueError unless ``x`` is a finite floating [B,P,3] tensor (P > 0 unless allowed)."""
    if not isinstance(x, Tensor):
        raise ValueError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if x.dim() != 3 or x.shape[-1] != 3:
        raise ValueError(f"{name} must have shape [B,P,3], got {tuple(x.shape)}")
    if not x.is_floating_point():
        raise ValueError(f"{name} must be a floating tensor, got {x.dtype}")
    if x.shape[1] == 0 and not allow_empty:
        raise ValueError(f"{name} is an empty point cloud (P == 0)")
    if not all_finite(x):
        raise ValueError(f"{name} contains NaN or inf coordinates")


def all_finite(x: Tensor) -> bool:
    """Whether every value of ``x`` is finite; True while `tracing` (the values are not known)."""
    return tracing() or not x.numel() or bool(torch.isfinite(x).all())


def check_pair(xyz: Tensor, other: Tensor, other_name: str) -> None:
    if other.shape[0] != xyz.shape[0]:
        raise ValueError(f"batch sizes differ: xyz has B={xyz.shape[0]}, {other_name} has B={other.shape[0]}")
    if other.dtype != xyz.dtype or other.device != xyz.device:
        raise ValueError(f"{other_name} must match xyz in dtype and device ({xyz.dtype}, {xyz.device}), "
                         f"got ({other.dtype}, {other.device})")


def use_fast_path(backend: str, xyz: Tensor) -> bool:
    """True for the numpy/scipy path: "fast", or "auto" on a float32 CPU tensor outside
    `tracing` (torch.export / torch.compile see no numpy: "auto" takes the torch path there)."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}, expected one of {BACKENDS}")
    if backend == "auto" and tracing():
        return False
    cpu_f32 = xyz.device.type == "cpu" and xyz.dtype == torch.float32
    if backend == "fast" and not cpu_f32:
        raise ValueError(f"backend='fast' needs float32 CPU tensors, got {xyz.dtype} on {xyz.device}")
    # an empty batch has nothing to hand to numpy; the torch path returns the empty result
    return (backend == "fast" or (backend == "auto" and cpu_f32)) and xyz.shape[0] > 0


def sq_dist(a: Tensor, b: Tensor) -> Tensor:
    """Squared distance of broadcast points [...,3] as ``(dx*dx + dy*dy) + dz*dz``.

    Never ``|a|^2 + |b|^2 - 2ab``: with this form an exact 90-degree yaw rotation (swap/negate x
    and y) gives bitwise identical distances, and the numpy fast path reproduces it bit for bit.
    """
    d = a - b
    dx, dy, dz = d.unbind(-1)
    return dx * dx + dy * dy + dz * dz


def chunk_size(rows_per_item: int, budget: int = 1 << 22) -> int:
    """How many rows of length ``rows_per_item`` fit in ``budget`` elements (at least 1)."""
    return max(1, budget // max(1, rows_per_item))
