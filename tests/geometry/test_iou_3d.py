"""Rotated 3D / bird's-eye IoU against shapely polygons, plus the degenerate cases."""

import math

import numpy as np
import pytest
import shapely  # the test extra's reference (pip install -e '.[test]'); missing = a broken install
import torch

from eon.geometry import iou
from eon.geometry.boxes import box_corners
from eon.geometry.group import rotate_boxes_by_element
from eon.geometry.iou import box_intersection_3d, box_iou_3d, box_iou_bev


def _random_boxes(k, gen, spread=1.0):
    center = (torch.rand(k, 3, generator=gen, dtype=torch.float64) * 2 - 1) * spread
    size = torch.rand(k, 3, generator=gen, dtype=torch.float64) * 2 + 0.05
    yaw = (torch.rand(k, 1, generator=gen, dtype=torch.float64) * 2 - 1) * math.pi
    return torch.cat([center, size, yaw], -1)


def _hard_pairs(gen):
    """~2600 pairs: random overlapping, near-identical, identical, axis-aligned, quarter-turned."""
    a, b = _random_boxes(1200, gen), _random_boxes(1200, gen)
    near = _random_boxes(400, gen)
    near_b = near + torch.randn(400, 7, generator=gen, dtype=torch.float64) * 1e-4
    same = _random_boxes(200, gen)
    axis = _random_boxes(400, gen)
    axis[:, 6] = torch.randint(-2, 2, (400,), generator=gen).double() * (math.pi / 2)
    axis_b = axis.clone()
    axis_b[:, :3] += torch.randint(-3, 4, (400, 3), generator=gen).double() * 0.25  # shared edges / faces
    axis_b[:200, 6] = torch.randint(-2, 2, (200,), generator=gen).double() * (math.pi / 2)
    swapped = _random_boxes(400, gen)  # the same box described with dx, dy swapped and yaw + pi/2
    swapped_b = swapped[:, [0, 1, 2, 4, 3, 5, 6]].clone()
    swapped_b[:, 6] += math.pi / 2
    swapped_b[200:, :2] += 0.3
    first = torch.cat([a, near, same, axis, swapped])
    second = torch.cat([b, near_b, same, axis_b, swapped_b])
    return first, second


def _shapely_iou(a, b):
    """Reference IoU (3D, BEV) per pair a[i], b[i] with shapely polygons, in float64."""
    polys_a = shapely.polygons(box_corners(a)[:, :4, :2].numpy())
    polys_b = shapely.polygons(box_corners(b)[:, :4, :2].numpy())
    inter = shapely.area(shapely.intersection(polys_a, polys_b))
    area_a, area_b = shapely.area(polys_a), shapely.area(polys_b)
    a, b = a.numpy(), b.numpy()
    top = np.minimum(a[:, 2] + a[:, 5] / 2, b[:, 2] + b[:, 5] / 2)
    bottom = np.maximum(a[:, 2] - a[:, 5] / 2, b[:, 2] - b[:, 5] / 2)
    inter3 = inter * np.clip(top - bottom, 0, None)
    vol_a, vol_b = a[:, 3:6].prod(1), b[:, 3:6].prod(1)
    return inter3 / (vol_a + vol_b - inter3), inter / (area_a + area_b - inter)


def _paired(fn, a, b):
    """fn on aligned pairs, through the batched path: [K,1,7] x [K,1,7] -> [K]."""
    return fn(a[:, None], b[:, None])[:, 0, 0]


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_agrees_with_shapely(dtype):
    gen = torch.Generator().manual_seed(0)
    a, b = _hard_pairs(gen)
    ref_3d, ref_bev = _shapely_iou(a, b)
    assert (ref_3d > 0).mean() > 0.5 and (ref_3d == 0).sum() > 20  # overlapping often, not always
    got_3d = _paired(box_iou_3d, a.to(dtype), b.to(dtype)).double().numpy()
    got_bev = _paired(box_iou_bev, a.to(dtype), b.to(dtype)).double().numpy()
    np.testing.assert_allclose(got_3d, ref_3d, atol=1e-5, rtol=0)
    np.testing.assert_allclose(got_bev, ref_bev, atol=1e-5, rtol=0)


def test_identical_boxes_far_from_origin():
    gen = torch.Generator().manual_seed(1)
    boxes = _random_boxes(300, gen, spread=50.0).float()
    torch.testing.assert_close(_paired(box_iou_3d, boxes, boxes), torch.ones(300), atol=1e-6, rtol=0)
    torch.testing.assert_close(_paired(box_iou_bev, boxes, boxes), torch.ones(300), atol=1e-6, rtol=0)


def test_disjoint_touching_and_containment():
    unit = torch.tensor([[0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.3]], dtype=torch.float64)
    far = unit + torch.tensor([[5.0, 0, 0, 0, 0, 0, 0]], dtype=torch.float64)
    above = unit + torch.tensor([[0, 0, 1.0, 0, 0, 0, 0]], dtype=torch.float64)  # touching faces in z
    c, s = math.cos(0.3), math.sin(0.3)
    beside = unit + torch.tensor([[c, s, 0, 0, 0, 0, 0]], dtype=torch.float64)  # touching faces in x'
    inner = torch.tensor([[0.1, 0.0, 0.1, 0.5, 0.4, 0.3, 1.1]], dtype=torch.float64)
    assert box_iou_3d(unit, far).item() == 0.0
    assert box_iou_3d(unit, above).item() == 0.0
    assert box_iou_bev(unit, above).item() == pytest.approx(1.0, abs=1e-12)
    assert box_iou_3d(unit, beside).item() == pytest.approx(0.0, abs=1e-12)
    assert box_iou_3d(unit, inner).item() == pytest.approx(0.5 * 0.4 * 0.3, abs=1e-12)
    assert box_intersection_3d(unit, inner).item() == pytest.approx(0.5 * 0.4 * 0.3, abs=1e-12)


def test_quarter_turn_and_parallel_edges():
    wide = torch.tensor([[0.0, 0.0, 0.0, 2.0, 1.0, 1.0, 0.0]])
    tall = torch.tensor([[0.0, 0.0, 0.0, 1.0, 2.0, 1.0, math.pi / 2]])  # the same box
    cross = torch.tensor([[0.0, 0.0, 0.0, 2.0, 1.0, 1.0, math.pi / 2]])  # a plus sign: overlap 1x1
    shifted = torch.tensor([[0.5, 0.0, 0.0, 2.0, 1.0, 1.0, 0.0]])  # collinear edges, overlap 1.5
    assert box_iou_3d(wide, tall).item() == pytest.approx(1.0, abs=1e-6)
    assert box_iou_3d(wide, cross).item() == pytest.approx(1.0 / 3.0, abs=1e-6)
    assert box_iou_3d(wide, shifted).item() == pytest.approx(1.5 / 2.5, abs=1e-6)
    assert box_iou_3d(wide, wide + torch.tensor([[0, 0, 0, 0, 0, 0, math.pi]])).item() == pytest.approx(1, abs=1e-6)


def test_symmetric_and_rotation_invariant():
    gen = torch.Generator().manual_seed(2)
    a, b = _random_boxes(40, gen).float(), _random_boxes(30, gen).float()
    m = box_iou_3d(a, b)
    assert m.shape == (40, 30) and (m > 0).any()
    torch.testing.assert_close(box_iou_3d(b, a), m.T, atol=1e-6, rtol=0)
    for k in range(1, 4):
        rotated = box_iou_3d(rotate_boxes_by_element(a, k, 4), rotate_boxes_by_element(b, k, 4))
        torch.testing.assert_close(rotated, m, atol=1e-6, rtol=0)


def test_batched_matches_unbatched_and_chunking(monkeypatch):
    gen = torch.Generator().manual_seed(3)
    a, b = _random_boxes(3 * 20, gen).view(3, 20, 7), _random_boxes(3 * 9, gen).view(3, 9, 7)
    batched_3d, batched_bev = box_iou_3d(a, b), box_iou_bev(a, b)
    assert batched_3d.shape == (3, 20, 9)
    for i in range(3):
        torch.testing.assert_close(batched_3d[i], box_iou_3d(a[i], b[i]), atol=1e-12, rtol=0)
        torch.testing.assert_close(batched_bev[i], box_iou_bev(a[i], b[i]), atol=1e-12, rtol=0)
    monkeypatch.setattr(iou, "_PAIRS_PER_CHUNK", 7)  # several rows per chunk, then one row per chunk
    torch.testing.assert_close(box_iou_3d(a, b), batched_3d, atol=1e-12, rtol=0)
    monkeypatch.setattr(iou, "_PAIRS_PER_CHUNK", 1)
    torch.testing.assert_close(box_iou_3d(a[0], b[0]), batched_3d[0], atol=1e-12, rtol=0)


def test_empty_inputs():
    boxes = torch.tensor([[0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0]])
    assert box_iou_3d(boxes[:0], boxes).shape == (0, 1)
    assert box_iou_bev(boxes, boxes[:0]).shape == (1, 0)
    assert box_iou_3d(torch.zeros(2, 0, 7), torch.zeros(2, 3, 7) + 1).shape == (2, 0, 3)


def test_bad_inputs_raise():
    good = torch.tensor([[0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0]])
    with pytest.raises(ValueError, match="IoU input a: box 0 has a NaN"):
        box_iou_3d(good * float("nan"), good)
    with pytest.raises(ValueError, match="IoU input b: box 0 has a size <= 0"):
        box_iou_bev(good, good * torch.tensor([1.0, 1, 1, 1, 0, 1, 1]))
    with pytest.raises(ValueError, match=r"\[N,7\],\[M,7\] or \[B,N,7\],\[B,M,7\]"):
        box_iou_3d(good, good[None])
    with pytest.raises(ValueError, match="same dtype"):
        box_iou_3d(good, good.double())
