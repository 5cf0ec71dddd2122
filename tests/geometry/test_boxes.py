"""Oriented boxes: corners, local frames, points in boxes, validation messages."""

import math

import pytest
import torch

from eon.geometry.boxes import box_corners, points_in_boxes, points_to_box_frame, validate_boxes
from eon.geometry.group import rotate_boxes_by_element, rotate_points_by_element


def _random_boxes(k, generator=None):
    center = torch.rand(k, 3, generator=generator) * 6 - 3
    size = torch.rand(k, 3, generator=generator) * 2 + 0.2
    yaw = (torch.rand(k, 1, generator=generator) * 2 - 1) * math.pi
    return torch.cat([center, size, yaw], -1)


def test_corners_axis_aligned_and_order():
    box = torch.tensor([1.0, 2.0, 3.0, 4.0, 2.0, 1.0, 0.0])
    expected = torch.tensor(
        [[3, 3, 2.5], [-1, 3, 2.5], [-1, 1, 2.5], [3, 1, 2.5], [3, 3, 3.5], [-1, 3, 3.5], [-1, 1, 3.5], [3, 1, 3.5]]
    )
    torch.testing.assert_close(box_corners(box), expected)


def test_corners_rotated_quarter_turn():
    box = torch.tensor([[0.0, 0.0, 0.0, 2.0, 1.0, 1.0, math.pi / 2]], dtype=torch.float64)
    corners = box_corners(box)[0]
    assert corners.shape == (8, 3)
    # the long side (2) now runs along y
    torch.testing.assert_close(corners[0], torch.tensor([-0.5, 1.0, -0.5], dtype=torch.float64))
    torch.testing.assert_close(corners[:, 1].abs().max(), torch.tensor(1.0, dtype=torch.float64))


def test_corner_order_is_ccw_bottom_then_top():
    boxes = _random_boxes(30).double()
    corners = box_corners(boxes)
    bottom, top = corners[:, :4], corners[:, 4:]
    torch.testing.assert_close(top[..., :2], bottom[..., :2])
    torch.testing.assert_close(top[..., 2] - bottom[..., 2], boxes[:, None, 5].expand(-1, 4))
    x, y = bottom[..., 0], bottom[..., 1]
    area = 0.5 * (x * y.roll(-1, -1) - x.roll(-1, -1) * y).sum(-1)  # positive when CCW
    torch.testing.assert_close(area, boxes[:, 3] * boxes[:, 4])


def test_points_to_box_frame_of_corners():
    boxes = _random_boxes(5).double()
    corners = box_corners(boxes)  # [5,8,3]
    for i in range(5):
        local = points_to_box_frame(corners[i], boxes)[:, i]  # [8,3]
        torch.testing.assert_close(local.abs(), 0.5 * boxes[i, 3:6].expand(8, 3))


def test_points_in_boxes_hand_cases():
    boxes = torch.tensor([[0.0, 0.0, 0.0, 2.0, 1.0, 1.0, 0.0], [5.0, 0.0, 0.0, 2.0, 2.0, 2.0, math.pi / 4]])
    points = torch.tensor(
        [
            [0.0, 0.0, 0.0],  # center of box 0
            [1.0, 0.5, 0.5],  # a corner of box 0 (inclusive)
            [1.01, 0.0, 0.0],  # just outside box 0 in x
            [0.0, 0.51, 0.0],  # just outside box 0 in y
            [5.0 + 1.3, 0.0, 0.0],  # inside rotated box 1 along its diagonal (half-diagonal 1.41)
            [5.0 + 0.95, 0.95, 0.0],  # outside box 1: beyond its face at distance 1 along (1,1)/sqrt2
        ]
    )
    mask = points_in_boxes(points, boxes)
    expected = torch.tensor(
        [[True, False], [True, False], [False, False], [False, False], [False, True], [False, False]]
    )
    assert torch.equal(mask, expected)


def test_points_in_boxes_batched_matches_unbatched():
    gen = torch.Generator().manual_seed(0)
    boxes = torch.stack([_random_boxes(6, gen) for _ in range(3)])
    points = torch.rand(3, 200, 3, generator=gen) * 8 - 4
    batched = points_in_boxes(points, boxes)
    assert batched.shape == (3, 200, 6)
    for b in range(3):
        assert torch.equal(batched[b], points_in_boxes(points[b], boxes[b]))
    assert points_in_boxes(points[0], boxes[0, :0]).shape == (200, 0)


@pytest.mark.parametrize("n", [4, 6])
def test_points_rotate_with_their_boxes(n):
    gen = torch.Generator().manual_seed(1)
    boxes = _random_boxes(8, gen).double()
    points = (torch.rand(2000, 3, generator=gen) * 8 - 4).double()
    mask = points_in_boxes(points, boxes)
    assert mask.any()
    local = points_to_box_frame(points, boxes).abs()
    margin = (0.5 * boxes[None, :, 3:6] - local).abs().amin(-1)
    clear = margin > 1e-6  # drop points within rounding of a face
    for k in range(n):
        rotated = points_in_boxes(rotate_points_by_element(points, k, n), rotate_boxes_by_element(boxes, k, n))
        assert torch.equal(rotated[clear], mask[clear])
        if n == 4:
            assert torch.equal(rotated, mask)  # exact rotations: bitwise the same answer


def test_validate_boxes_messages():
    good = _random_boxes(4)
    assert validate_boxes(good, "ok.txt") is good
    assert validate_boxes(torch.zeros(0, 7), "empty").shape == (0, 7)
    bad = good.clone()
    bad[2, 0] = float("nan")
    with pytest.raises(ValueError, match=r"scene_7\.txt: box 2 has a NaN or infinite value"):
        validate_boxes(bad, source="scene_7.txt")
    bad = good.clone()
    bad[1, 6] = float("inf")
    with pytest.raises(ValueError, match="box 1 has a NaN or infinite"):
        validate_boxes(bad, source="x")
    for value in (0.0, -1.0):
        bad = good.clone()
        bad[3, 4] = value
        with pytest.raises(ValueError, match=r"labels\.json: box 3 has a size <= 0"):
            validate_boxes(bad, source="labels.json")
    batched = torch.stack([good, good])
    batched[1, 2, 5] = 0.0
    with pytest.raises(ValueError, match=r"batch: box \(1, 2\) has a size <= 0"):
        validate_boxes(batched, source="batch")
    with pytest.raises(ValueError, match=r"boxes from f\.txt must have shape \[\.\.\., 7\]"):
        validate_boxes(torch.zeros(3, 6), source="f.txt")


def test_shape_errors():
    with pytest.raises(ValueError, match=r"\[\.\.\., 7\]"):
        box_corners(torch.zeros(4, 5))
    with pytest.raises(ValueError, match="points must have shape"):
        points_in_boxes(torch.zeros(10, 2), torch.zeros(3, 7))
    with pytest.raises(ValueError, match="must be"):
        points_in_boxes(torch.zeros(2, 10, 3), torch.zeros(3, 7))
