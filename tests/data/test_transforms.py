"""Per-scene transforms keep points, boxes and instance labels consistent."""

import math

import numpy as np
import pytest
import torch

from eon.data.transforms import ground_points
from eon.data import (
    Compose,
    HeightFeature,
    ObjectRotationAugmentation,
    ProceduralIndoor,
    RandomFlip,
    RandomScale,
    RandomYawRotation,
    ResamplePoints,
    make_scene,
)
from eon.geometry.boxes import box_corners, points_in_boxes
from eon.geometry.group import rotate_points_yaw


@pytest.fixture(scope="module")
def scene():
    td = ProceduralIndoor("train", 1, seed=21, density=200.0)[0]
    # tag every point with its original index, to follow it through the transforms
    td["point_features"] = torch.arange(td["points"].shape[0], dtype=torch.float32).unsqueeze(-1)
    return td


def _foreground_inside(td):
    instance = td["instance"]
    fg = torch.nonzero(instance >= 0)[:, 0]
    return bool(points_in_boxes(td["points"], td["gt", "boxes"])[fg, instance[fg]].all())


def _snapshot(td):
    return {k: td[k].clone() for k in td.keys(include_nested=True, leaves_only=True)}


TRANSFORMS = {
    "resample_down": ResamplePoints(5000, seed=0),
    "resample_up": ResamplePoints(40000, seed=0),
    "height": HeightFeature(),
    "flip": RandomFlip(p=1.0, seed=0),
    "yaw": RandomYawRotation(seed=0),
    "scale": RandomScale(0.8, 1.2, seed=0),
    "objaug": ObjectRotationAugmentation(seed=0),
    "composed": Compose(
        [ObjectRotationAugmentation(seed=1), RandomFlip(seed=2), RandomYawRotation(seed=3), RandomScale(seed=4), ResamplePoints(8000, seed=5), HeightFeature()]
    ),
}


@pytest.mark.parametrize("name", list(TRANSFORMS))
def test_foreground_stays_in_its_box_and_input_is_untouched(scene, name):
    before = _snapshot(scene)
    out = TRANSFORMS[name](scene)
    assert _foreground_inside(scene) and _foreground_inside(out)
    for key, value in before.items():
        assert torch.equal(scene[key], value), f"{name} modified its input's {key}"
    # per-point keys stay in sync: the tag feature says where every point came from
    source = out["point_features"][:, 0].long()
    assert torch.equal(out["instance"], scene["instance"][source])
    assert out["points"].shape[0] == out["instance"].shape[0] == out["point_features"].shape[0]


def test_same_seed_same_result(scene):
    make = lambda: Compose([ObjectRotationAugmentation(seed=7), RandomYawRotation(seed=8), ResamplePoints(3000, seed=9)])  # noqa: E731
    a, b = make()(scene), make()(scene)
    assert torch.equal(a["points"], b["points"]) and torch.equal(a["gt", "boxes"], b["gt", "boxes"])
    c = Compose([ObjectRotationAugmentation(seed=70), RandomYawRotation(seed=8), ResamplePoints(3000, seed=9)])(scene)
    assert not torch.equal(a["gt", "boxes"], c["gt", "boxes"])


def test_resample_points(scene):
    total = scene["points"].shape[0]
    down = ResamplePoints(5000, seed=1)(scene)
    source = down["point_features"][:, 0].long()
    assert len(torch.unique(source)) == 5000  # without replacement
    assert torch.equal(down["points"], scene["points"][source])
    up = ResamplePoints(total + 500, seed=1)(scene)
    assert len(torch.unique(up["point_features"][:, 0])) == total  # every point kept, some repeated
    with pytest.raises(ValueError, match=rf"{total} points, fewer than the {total + 1} requested"):
        ResamplePoints(total + 1, allow_upsample=False)(scene)


def test_height_feature_against_numpy_percentile():
    points = torch.rand(500, 3) * torch.tensor([4.0, 4.0, 2.5])
    td = make_scene(points, torch.rand(500, 2))
    out = HeightFeature()(td)
    floor = np.percentile(points[:, 2].numpy(), 1.0)  # numpy's default (linear) percentile
    assert out["point_features"].shape == (500, 3)
    assert torch.equal(out["point_features"][:, :2], td["point_features"])
    assert np.allclose(out["point_features"][:, 2].numpy(), points[:, 2].numpy() - floor, atol=1e-5)


def test_flip_mirrors_box_corners_and_is_an_involution(scene):
    flip = RandomFlip(p=1.0)
    once = flip(scene)
    mirrored = box_corners(scene["gt", "boxes"]) * torch.tensor([-1.0, 1.0, 1.0])
    # a mirrored box is the same point set: compare corners as sets, per box
    flipped = box_corners(once["gt", "boxes"])
    distance = torch.cdist(mirrored, flipped)  # [K,8,8]
    assert (distance.min(-1).values < 1e-4).all()
    twice = flip(once)
    assert torch.equal(twice["points"], scene["points"])
    assert torch.allclose(twice["gt", "boxes"], scene["gt", "boxes"], atol=1e-5)
    assert RandomFlip(p=0.0)(scene) is scene


def test_yaw_rotation_rotates_box_corners(scene):
    rotation = RandomYawRotation(max_angle=math.pi, seed=3)
    angle = -math.pi + 2 * math.pi * torch.rand((), generator=torch.Generator().manual_seed(3))
    out = rotation(scene)
    expected = rotate_points_yaw(box_corners(scene["gt", "boxes"]), angle)
    assert torch.allclose(box_corners(out["gt", "boxes"]), expected, atol=1e-4)
    assert torch.allclose(out["points"], rotate_points_yaw(scene["points"], angle), atol=1e-5)


def test_scale_scales_points_centres_and_sizes(scene):
    out = RandomScale(0.5, 2.0, seed=4)(scene)
    factor = out["gt", "boxes"][0, 3] / scene["gt", "boxes"][0, 3]
    assert 0.5 <= factor <= 2.0
    assert torch.allclose(out["points"], scene["points"] * factor, atol=1e-5)
    assert torch.allclose(out["gt", "boxes"][:, :6], scene["gt", "boxes"][:, :6] * factor, atol=1e-5)
    assert torch.equal(out["gt", "boxes"][:, 6], scene["gt", "boxes"][:, 6])


def test_object_rotation_moves_each_object_rigidly_about_its_centre(scene):
    out = ObjectRotationAugmentation(max_angle=math.pi, seed=5)(scene)
    instance = scene["instance"]
    background = instance < 0
    assert torch.equal(out["points"][background], scene["points"][background])
    before, after = scene["gt", "boxes"], out["gt", "boxes"]
    assert torch.equal(after[:, :6], before[:, :6])
    assert not torch.allclose(after[:, 6], before[:, 6])
    for k in range(before.shape[0]):
        own = instance == k
        angle = after[k, 6] - before[k, 6]
        expected = rotate_points_yaw(scene["points"][own] - before[k, :3], angle) + before[k, :3]
        assert torch.allclose(out["points"][own], expected, atol=1e-4)


def test_transforms_reject_empty_clouds():
    td = make_scene(torch.zeros(1, 3), validate=False)
    td["points"], td["point_features"], td["instance"] = torch.zeros(0, 3), torch.zeros(0, 0), torch.zeros(0, dtype=torch.long)
    with pytest.raises(ValueError, match="empty point cloud"):
        ResamplePoints(10)(td)
    with pytest.raises(ValueError, match="empty point cloud"):
        HeightFeature()(td)
    with pytest.raises(ValueError, match="num_points"):
        ResamplePoints(0)
    with pytest.raises(ValueError, match="low"):
        RandomScale(1.2, 0.8)


def _street(num_ground=12000, num_object=600, seed=0):
    """A flat road at z = -1.7 (gently sloped, a 2 cm step every cell) and one standing object
    of points 0.3-1.8 m above it: points [P,3], object mask [P]."""
    g = torch.Generator().manual_seed(seed)
    road = torch.rand(num_ground, 2, generator=g) * 40 - 20
    road_z = -1.7 + 0.01 * road[:, 0]
    body = torch.rand(num_object, 3, generator=g) * torch.tensor([0.6, 0.8, 1.5]) + torch.tensor([5.0, 3.0, 0.3])
    body_z = body[:, 2] - 1.7 + 0.01 * body[:, 0]
    points = torch.cat([torch.cat([road, road_z[:, None]], 1), torch.cat([body[:, :2], body_z[:, None]], 1)])
    return points, torch.arange(len(points)) >= num_ground


def test_ground_points_are_the_road_and_turn_with_the_scene():
    points, on_object = _street()
    ground = ground_points(points)
    assert ground[~on_object].all() and not ground[on_object].any()
    for k in range(1, 4):  # a quarter turn maps the grid of cells onto itself
        assert torch.equal(ground_points(rotate_points_yaw(points, torch.tensor(k * math.pi / 2))), ground)


def test_ground_share_caps_the_road_and_keeps_the_objects():
    points, on_object = _street()
    scene = make_scene(points, torch.arange(len(points), dtype=torch.float32)[:, None])  # feature: which point
    out = ResamplePoints(4096, seed=0, ground_share=0.25)(scene)
    picked = out["point_features"][:, 0].long()
    assert len(picked.unique()) == 4096  # no repeats
    assert on_object[picked].sum() == 600  # too few off the ground for their 3072: all taken, the road tops up
    many, _ = _street(num_ground=12000, num_object=0)
    body = torch.rand(5000, 3, generator=torch.Generator().manual_seed(1)) + torch.tensor([5.0, 3.0, -1.2])
    scene = make_scene(torch.cat([many, body]), torch.arange(17000, dtype=torch.float32)[:, None])
    picked = ResamplePoints(4096, seed=0, ground_share=0.25)(scene)["point_features"][:, 0].long()
    assert (picked < 12000).sum() == 1024  # the road's share exactly
    uniform = ResamplePoints(4096, seed=0)(scene)["point_features"][:, 0].long()
    assert (uniform < 12000).sum() > 2500  # a uniform draw is mostly road
    with pytest.raises(ValueError, match="ground_share"):
        ResamplePoints(4096, ground_share=1.5)
