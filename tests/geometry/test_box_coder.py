"""VoteNet heading/size coding: bin layout, residual ranges, exact round trips, argument checks."""

import math

import pytest
import torch

from eon.geometry.box_coder import BoxCoder
from eon.geometry.group import wrap_angle

MEAN_SIZES = torch.tensor([[0.6, 0.6, 0.9], [1.5, 0.8, 0.75], [2.0, 1.5, 0.5]])


@pytest.mark.parametrize("num_bins", [1, 4, 12, 13])
def test_heading_round_trip(num_bins):
    coder = BoxCoder(num_bins, MEAN_SIZES)
    gen = torch.Generator().manual_seed(num_bins)
    step = 2 * math.pi / num_bins
    edges = torch.arange(-2 * num_bins, 2 * num_bins + 1) * step + step / 2  # bin boundaries
    yaw = torch.cat([(torch.rand(5000, generator=gen) * 2 - 1) * 3 * math.pi, edges, edges - 1e-6, edges + 1e-6])
    heading_bin, residual = coder.encode_heading(yaw)
    assert heading_bin.dtype == torch.long
    assert heading_bin.min() >= 0 and heading_bin.max() < num_bins
    assert residual.min() >= -1.0 and residual.max() < 1.0
    decoded = coder.decode_heading(heading_bin, residual)
    assert decoded.min() >= -math.pi and decoded.max() < math.pi
    assert wrap_angle(decoded - yaw).abs().max() < 1e-5


def test_heading_bins_are_centred():
    coder = BoxCoder(4, MEAN_SIZES)
    centres = torch.tensor([0.0, math.pi / 2, -math.pi, -math.pi / 2])
    heading_bin, residual = coder.encode_heading(centres)
    assert heading_bin.tolist() == [0, 1, 2, 3]
    assert residual.abs().max() < 1e-6
    heading_bin, residual = coder.encode_heading(torch.tensor([math.pi / 4 + 0.01, math.pi / 4 - 0.01]))
    assert heading_bin.tolist() == [1, 0]
    torch.testing.assert_close(residual, torch.tensor([-1 + 0.01 / (math.pi / 4), 1 - 0.01 / (math.pi / 4)]))
    yaw = coder.decode_heading(torch.tensor([3]), torch.tensor([0.5]))
    torch.testing.assert_close(yaw, torch.tensor([-math.pi / 2 + math.pi / 8]))


def test_size_round_trip():
    coder = BoxCoder(12, MEAN_SIZES)
    gen = torch.Generator().manual_seed(0)
    size_class = torch.randint(0, 3, (4, 50), generator=gen)
    size = torch.rand(4, 50, 3, generator=gen) * 3 + 0.05
    residual = coder.encode_size(size, size_class)
    torch.testing.assert_close(residual, (size - MEAN_SIZES[size_class]) / MEAN_SIZES[size_class])
    torch.testing.assert_close(coder.decode_size(size_class, residual), size, atol=1e-5, rtol=1e-5)
    assert coder.encode_size(MEAN_SIZES, torch.arange(3)).abs().max() == 0


def test_follows_device_and_dtype():
    coder = BoxCoder(4, MEAN_SIZES).double()
    assert coder.mean_sizes.dtype == torch.float64
    assert [name for name, _ in coder.named_buffers()] == ["mean_sizes"]


def test_argument_errors():
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="num_heading_bins"):
            BoxCoder(bad, MEAN_SIZES)
    with pytest.raises(ValueError, match=r"mean_sizes must have shape \[C, 3\]"):
        BoxCoder(4, torch.ones(3, 2))
    with pytest.raises(ValueError, match="finite and positive"):
        BoxCoder(4, torch.tensor([[1.0, 0.0, 1.0]]))
    coder = BoxCoder(4, MEAN_SIZES)
    with pytest.raises(ValueError, match=r"size_class must be in \[0, 3\)"):
        coder.encode_size(torch.ones(2, 3), torch.tensor([0, 3]))
    with pytest.raises(ValueError, match="size_class"):
        coder.decode_size(torch.tensor([-1]), torch.zeros(1, 3))
