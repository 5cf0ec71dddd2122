"""The yaw group C_N: exact matrices, angle wrapping, orientation bins, exact rotations."""

import math

import pytest
import torch

from eon.geometry import group
from eon.geometry.boxes import box_corners


def test_c4_matrices_are_exact():
    mats = group.group_matrices(4, dtype=torch.float64)
    expected = torch.tensor(
        [
            [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
            [[0, -1, 0], [1, 0, 0], [0, 0, 1]],
            [[-1, 0, 0], [0, -1, 0], [0, 0, 1]],
            [[0, 1, 0], [-1, 0, 0], [0, 0, 1]],
        ],
        dtype=torch.float64,
    )
    assert torch.equal(mats, expected)
    assert torch.equal(group.group_matrices_2d(4), expected[:, :2, :2].float())


@pytest.mark.parametrize("n", [1, 3, 6, 8])
def test_matrices_match_yaw_matrix_and_compose(n):
    mats = group.group_matrices(n, dtype=torch.float64)
    angles = group.group_angles(n, dtype=torch.float64)
    torch.testing.assert_close(mats, group.yaw_matrix(angles), atol=1e-12, rtol=0)
    for i in range(n):
        for j in range(n):
            torch.testing.assert_close(mats[i] @ mats[j], mats[(i + j) % n], atol=1e-12, rtol=0)


def test_bad_group_order_raises():
    for bad in (0, -2, 2.0):
        with pytest.raises(ValueError, match="num_rotations"):
            group.group_matrices(bad)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_wrap_angle_range_and_edges(dtype):
    angles = torch.cat(
        [
            (torch.rand(10000, dtype=dtype) * 2 - 1) * 50,
            torch.tensor([math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 0.0, -1e-20, 1e-20, 2 * math.pi], dtype=dtype),
        ]
    )
    wrapped = group.wrap_angle(angles)
    assert (wrapped >= -math.pi).all() and (wrapped < math.pi).all()
    turns = (angles - wrapped) / (2 * math.pi)
    torch.testing.assert_close(turns, turns.round(), atol=1e-4, rtol=0)
    assert float(group.wrap_angle(torch.tensor(math.pi, dtype=dtype))) == pytest.approx(-math.pi)
    assert float(group.wrap_angle(torch.tensor(0.25, dtype=dtype))) == pytest.approx(0.25)


def test_yaw_to_bin():
    n = 4
    k = torch.arange(-8, 9)
    yaw = k * (2 * math.pi / n)
    for jitter in (0.0, 0.3, -0.3):
        assert torch.equal(group.yaw_to_bin(yaw + jitter, n), torch.remainder(k, n))
    assert group.yaw_to_bin(torch.tensor([0.9, -0.9]), 4).tolist() == [1, 3]
    assert group.yaw_to_bin(torch.zeros(2, 3), 4).dtype == torch.long


def test_rotation_by_quarter_turns_is_exact_permutation():
    points = torch.randn(100, 3)
    x, y, z = points.unbind(-1)
    expected = {
        0: torch.stack([x, y, z], -1),
        1: torch.stack([-y, x, z], -1),
        2: torch.stack([-x, -y, z], -1),
        3: torch.stack([y, -x, z], -1),
    }
    mats = group.group_matrices(4, dtype=torch.float64)
    for k in range(-4, 8):
        rotated = group.rotate_points_by_element(points, k, 4)
        assert torch.equal(rotated, expected[k % 4])
        torch.testing.assert_close(rotated.double(), points.double() @ mats[k % 4].T)


def test_rotation_by_general_element_matches_matrix():
    points = torch.randn(50, 3, dtype=torch.float64)
    mats = group.group_matrices(6, dtype=torch.float64)
    for k in range(6):
        torch.testing.assert_close(group.rotate_points_by_element(points, k, 6), points @ mats[k].T)
        torch.testing.assert_close(
            group.rotate_points_yaw(points, torch.tensor(2 * math.pi * k / 6, dtype=torch.float64)), points @ mats[k].T
        )


@pytest.mark.parametrize("n", [4, 6])
def test_rotate_boxes_rotates_their_corners(n):
    boxes = torch.cat([torch.randn(20, 3), torch.rand(20, 3) + 0.1, (torch.rand(20, 1) * 2 - 1) * math.pi], -1)
    boxes = boxes.double()
    for k in range(n):
        rotated = group.rotate_boxes_by_element(boxes, k, n)
        assert (rotated[:, 6] >= -math.pi).all() and (rotated[:, 6] < math.pi).all()
        assert torch.equal(rotated[:, 3:6], boxes[:, 3:6])
        expected = group.rotate_points_by_element(box_corners(boxes), k, n)
        torch.testing.assert_close(box_corners(rotated), expected)


def test_shift_group_axis_is_roll():
    f = torch.arange(2 * 3 * 4).reshape(2, 3, 4)
    shifted = group.shift_group_axis(f, 1)
    assert torch.equal(shifted[..., 1], f[..., 0]) and torch.equal(shifted[..., 0], f[..., 3])
