"""VoteNet-style coding of box headings (bin + residual) and sizes (class + residual)."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from eon.geometry.group import TWO_PI, wrap_angle
from eon.ops import tracing


class BoxCoder(nn.Module):
    """Heading bins centred at ``2*pi*i/num_heading_bins``; size residuals relative to class means.

    Residuals are normalized: heading by half a bin width (``pi/num_heading_bins``), so they lie in
    [-1, 1); size by the class mean size, ``(size - mean) / mean``. ``mean_sizes`` [C,3] is a
    buffer, so the coder follows ``.to(device)``.
    """

    def __init__(self, num_heading_bins: int, mean_sizes: Tensor):
        super().__init__()
        if isinstance(num_heading_bins, bool) or not isinstance(num_heading_bins, int) or num_heading_bins < 1:
            raise ValueError(f"num_heading_bins must be an integer >= 1, got {num_heading_bins!r}")
        mean_sizes = torch.as_tensor(mean_sizes, dtype=torch.float32)
        if mean_sizes.dim() != 2 or mean_sizes.shape[1] != 3 or mean_sizes.shape[0] == 0:
            raise ValueError(f"mean_sizes must have shape [C, 3] with C >= 1, got {list(mean_sizes.shape)}")
        if not torch.isfinite(mean_sizes).all() or (mean_sizes <= 0).any():
            raise ValueError(f"mean_sizes must be finite and positive, got {mean_sizes.tolist()}")
        self.num_heading_bins = num_heading_bins
        self.register_buffer("mean_sizes", mean_sizes)

    @property
    def num_size_classes(self) -> int:
        return self.mean_sizes.shape[0]

    @property
    def half_bin(self) -> float:
        return math.pi / self.num_heading_bins

    def encode_heading(self, yaw: Tensor) -> tuple[Tensor, Tensor]:
        """yaw [...] radians -> (bin long [...], residual [...] in [-1, 1))."""
        shifted = torch.remainder(yaw + self.half_bin, TWO_PI)  # in [0, 2*pi]; 2*pi only by rounding
        heading_bin = torch.floor(shifted / (2 * self.half_bin)).long().clamp(0, self.num_heading_bins - 1)
        # rounding can put an angle a hair below its bin's lower edge (clamped: an error of one ulp)
        # or exactly on its upper edge (that angle opens the next bin)
        residual = ((shifted - heading_bin * (2 * self.half_bin)) / self.half_bin - 1.0).clamp_min(-1.0)
        at_edge = residual >= 1.0
        heading_bin = torch.where(at_edge, (heading_bin + 1) % self.num_heading_bins, heading_bin)
        residual = torch.where(at_edge, residual - 2.0, residual)
        return heading_bin, residual

    def decode_heading(self, heading_bin: Tensor, residual: Tensor) -> Tensor:
        """(bin long [...], residual [...]) -> yaw [...] wrapped to [-pi, pi)."""
        return wrap_angle(heading_bin * (2 * self.half_bin) + residual * self.half_bin)

    def encode_size(self, size: Tensor, size_class: Tensor) -> Tensor:
        """size [...,3], size_class long [...] -> normalized residual [...,3]."""
        mean = self._class_means(size_class)
        return (size - mean) / mean

    def decode_size(self, size_class: Tensor, residual: Tensor) -> Tensor:
        """size_class long [...], normalized residual [...,3] -> size [...,3]."""
        return self._class_means(size_class) * (1.0 + residual)

    def _class_means(self, size_class: Tensor) -> Tensor:
        if size_class.numel() and not tracing() and (size_class.min() < 0 or size_class.max() >= self.num_size_classes):
            raise ValueError(
                f"size_class must be in [0, {self.num_size_classes}), got values in "
                f"[{int(size_class.min())}, {int(size_class.max())}]"
            )
        return self.mean_sizes[size_class]
