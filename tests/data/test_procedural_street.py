"""ProceduralStreet: determinism, tight boxes, sizes, orientation statistics, LiDAR rings,
occlusion, KITTI difficulty attributes, argument errors."""

import math

import numpy as np
import pytest
import torch

from eon.data.readers.kitti import KITTI_CLASSES, camera_to_lidar_boxes, difficulty, image_boxes
from eon.data.synthetic.street import (
    CALIB,
    CAR,
    CYCLIST,
    IMAGE_SHAPE,
    PEDESTRIAN,
    RING_ELEVATIONS_DEG,
    SENSOR_HEIGHT,
    ProceduralStreet,
    StreetLayout,
    build_object,
    place_parts,
)
from eon.geometry.boxes import box_corners, points_in_boxes


@pytest.fixture(scope="module")
def data():
    return ProceduralStreet("train", 8, seed=1)


@pytest.fixture(scope="module")
def scenes(data):
    return [data[i] for i in range(len(data))]


def test_same_split_seed_index_gives_identical_scene(scenes):
    a, b = scenes[2], ProceduralStreet("train", 8, seed=1)[2]  # a fresh dataset object
    for key in a.keys(include_nested=True, leaves_only=True):
        assert torch.equal(a[key], b[key]), key
    for other in (scenes[3], ProceduralStreet("train", 8, seed=2)[2], ProceduralStreet("val", 8, seed=1)[2]):
        assert other["points"].shape != a["points"].shape or not torch.equal(other["points"], a["points"])


def test_kept_scenes_are_generated_once_and_transforms_do_not_change_them(monkeypatch):
    data = ProceduralStreet("train", 2, seed=1, transform=lambda scene: scene.set("points", scene["points"] * 0))
    fresh = ProceduralStreet("train", 2, seed=1, cache=False)[1]
    calls = []
    generate = data.generate
    monkeypatch.setattr(data, "generate", lambda index: calls.append(index) or generate(index))
    for _ in range(3):
        assert (data[1]["points"] == 0).all()  # the transform ran on a copy ...
    assert calls == [1] and torch.equal(data._scenes[1]["points"], fresh["points"])  # ... of the one kept scene


def test_schema_point_count_and_camera_crop(scenes):
    for s in scenes:
        points, features = s["points"], s["point_features"]
        assert 14_000 < points.shape[0] < 24_000
        assert features.shape == (points.shape[0], 1) and 0 <= features.min() and features.max() <= 1
        azimuth = torch.atan2(points[:, 1], points[:, 0])
        # front camera crop (foreground returns clipped into their box may move a little)
        assert azimuth[s["instance"] < 0].abs().max() <= math.radians(45.0) + 1e-6
        assert azimuth.abs().max() <= math.radians(45.0) + 0.01
        assert torch.linalg.norm(points, dim=1).max() < 80.5
        assert set(s["gt", "labels"].tolist()) <= {0, 1, 2} and (s["gt", "symmetry"] == 0).all()
        # the sensor is SENSOR_HEIGHT above the (nearly flat) ground: the lowest returns near the car
        near = torch.linalg.norm(points[:, :2], dim=1) < 8
        assert abs(float(points[near, 2].quantile(0.05)) + SENSOR_HEIGHT) < 0.25
    everywhere = ProceduralStreet("val", 1, fov_deg=None)[0]["points"]
    assert (everywhere[:, 0] < -10).any() and everywhere.shape[0] > 3 * scenes[0]["points"].shape[0]


def test_every_foreground_point_is_inside_its_box_and_background_is_outside(scenes):
    for s in scenes:
        instance, boxes = s["instance"], s["gt", "boxes"]
        inside = points_in_boxes(s["points"], boxes)
        fg = torch.nonzero(instance >= 0)[:, 0]
        assert inside[fg, instance[fg]].all()
        assert not inside[instance < 0].any()
        counts = torch.bincount(instance[fg], minlength=len(boxes))
        assert (counts >= 5).all()  # objects nobody sees are removed


def test_class_sizes_are_plausible(data):
    boxes, labels = [], []
    for i in range(25):
        layout = data.layout(i)
        boxes.append(layout.boxes)
        labels.append(layout.labels)
    boxes, labels = np.concatenate(boxes), np.concatenate(labels)
    size = {k: boxes[labels == k, 3:6] for k in (CAR, PEDESTRIAN, CYCLIST)}
    assert min(len(v) for v in size.values()) >= 20
    car, ped, cyc = size[CAR], size[PEDESTRIAN], size[CYCLIST]
    for dims, lo, hi in ((car, (3.5, 1.5, 1.4), (4.8, 1.9, 1.7)), (cyc, (1.5, 0.5, 1.5), (1.9, 0.8, 1.9))):
        assert (dims >= np.array(lo) - 1e-9).all() and (dims <= np.array(hi) + 1e-9).all()
    assert (ped[:, 2] >= 1.5).all() and (ped[:, 2] <= 1.9).all()
    assert (ped[:, :2] > 0.2).all() and (ped[:, :2] < 1.0).all()
    assert 4.0 < car[:, 0].mean() < 4.3 and 0.9 < cyc[:, 0].mean() / 1.7 < 1.1
    for k in range(3):  # build_object's size is the tight extent of its parts, origin at the bottom centre
        parts, dims = build_object(k, np.random.default_rng(k))
        lo, hi = (parts[:, :3] - parts[:, 4:7]).min(0), (parts[:, :3] + parts[:, 4:7]).max(0)
        np.testing.assert_allclose(hi - lo, dims)
        np.testing.assert_allclose([lo[0] + hi[0], lo[1] + hi[1], lo[2]], 0.0, atol=1e-12)


def _deviation_deg(boxes, road_yaw, period):
    """|yaw - road_yaw| folded to the nearest multiple of ``period``, degrees."""
    d = np.remainder(boxes[:, 6] - road_yaw + period / 2, period) - period / 2
    return np.degrees(np.abs(d))


def test_pedestrians_face_anywhere_cars_and_cyclists_follow_the_road(data):
    dev = {CAR: [], PEDESTRIAN: [], CYCLIST: []}
    for i in range(30):
        layout = data.layout(i)
        for k in dev:
            # quarter turns: cars on the cross street are perpendicular to the main road
            dev[k].append(_deviation_deg(layout.boxes[layout.labels == k], layout.road_yaw, math.pi / 2))
    car, ped, cyc = (np.concatenate(dev[k]) for k in (CAR, PEDESTRIAN, CYCLIST))
    assert np.median(car) < 4.0 and np.mean(car < 10) > 0.7  # the rest: angle-parked or turning
    assert np.median(ped) > 15.0 and np.std(ped) > 3 * np.std(car[car < 10])
    assert np.median(car) < np.median(cyc) < np.median(ped)
    # uniform pedestrians fill the folded range [0, 45] evenly
    assert 0.1 < np.mean(ped < 9) < 0.35


def test_points_lie_on_the_lidar_rings(scenes):
    points = scenes[0]["points"].double()
    elevation = np.degrees(torch.atan2(points[:, 2], torch.linalg.norm(points[:, :2], dim=1)).numpy())
    ring_gap = np.abs(elevation[:, None] - RING_ELEVATIONS_DEG[None]).min(1)
    assert np.mean(ring_gap < 0.02) > 0.97
    nearest = np.abs(elevation[:, None] - RING_ELEVATIONS_DEG[None]).argmin(1)
    assert len(np.unique(nearest)) >= 56  # the upper rings see the sky in places
    # range-dependent density: the nearest 10 m hold far more points per square metre than 30-40 m
    r = torch.linalg.norm(points[:, :2], dim=1).numpy()
    assert np.sum(r < 10) / 10**2 > 10 * np.sum((r > 30) & (r < 40)) / (40**2 - 30**2)


def _car_layout(positions, rng):
    parts, boxes = [], []
    for k, (x, y) in enumerate(positions):
        p, (l, w, h) = build_object(CAR, rng)
        parts.append(place_parts(p, x, y, -SENSOR_HEIGHT, 0.0, owner=k))
        boxes.append([x, y, -SENSOR_HEIGHT + h / 2, l, w, h, 0.0])
    return StreetLayout(np.concatenate(parts), np.array(boxes), np.zeros(len(boxes), dtype=np.int64))


def test_an_object_behind_another_gets_fewer_points():
    data = ProceduralStreet("train", 1, noise=0.0, dropout=0.0)
    alone = data.scan(_car_layout([(20.0, 0.0)], np.random.default_rng(0)), np.random.default_rng(1))
    behind = data.scan(_car_layout([(20.0, 0.0), (10.0, 0.3)], np.random.default_rng(0)), np.random.default_rng(1))
    far_alone, far_behind = (alone.owner == 0).sum(), (behind.owner == 0).sum()
    assert far_alone > 100 and far_behind < 0.3 * far_alone
    assert alone.blocked[0] < 0.05 and behind.blocked[0] > 0.7 and behind.blocked[1] < 0.05
    beside = data.scan(_car_layout([(20.0, 0.0), (10.0, 6.0)], np.random.default_rng(0)), np.random.default_rng(1))
    assert (beside.owner == 0).sum() == far_alone  # nothing in between: the same rays


def test_difficulty_attributes_are_in_range_and_consistent(data, scenes):
    levels, occlusion = [], []
    for i, s in enumerate(scenes):
        a = data.frame_annotations(i)
        o = a.objects
        K = len(o.types)
        np.testing.assert_array_equal(a.lidar_boxes, s["gt", "boxes"].double().numpy())
        assert o.types == [KITTI_CLASSES[k] for k in s["gt", "labels"].tolist()]
        assert ((o.truncated >= 0) & (o.truncated <= 1)).all() and set(o.occluded.tolist()) <= {0, 1, 2}
        assert (o.bbox2d[:, 0] <= o.bbox2d[:, 2]).all() and (o.bbox2d[:, 1] <= o.bbox2d[:, 3]).all()
        assert (o.bbox2d >= 0).all() and (o.bbox2d[:, 2:] < [IMAGE_SHAPE[1], IMAGE_SHAPE[0]]).all()
        np.testing.assert_array_equal(a.difficulty, difficulty(o))
        back = camera_to_lidar_boxes(o.location, o.dims_hwl, o.rotation_y, data.calib(i))
        np.testing.assert_allclose(back[:, :6], a.lidar_boxes[:, :6], atol=1e-6)
        np.testing.assert_allclose(np.cos(back[:, 6] - a.lidar_boxes[:, 6]), 1.0, atol=1e-9)
        assert a.dontcare_bbox2d.shape == (0, 4) and len(a.difficulty) == K
        levels.append(a.difficulty)
        occlusion.append(o.occluded)
    levels, occlusion = np.concatenate(levels), np.concatenate(occlusion)
    assert {0, 1, 2} <= set(levels.tolist()) and {0, 1, 2} <= set(occlusion.tolist())


def test_image_boxes_match_projected_corners():
    boxes = np.array([[15.0, 2.0, -0.9, 4.2, 1.7, 1.5, 0.3], [8.0, -1.0, -0.8, 0.7, 0.6, 1.8, 2.0],
                      [12.0, 11.0, -0.9, 4.0, 1.8, 1.5, 0.0], [-10.0, 0.0, -0.9, 4.0, 1.8, 1.5, 0.0]])
    bbox, truncation = image_boxes(boxes, CALIB)
    corners = box_corners(torch.from_numpy(boxes)).numpy()
    rect = corners @ CALIB.velo_to_rect[:3, :3].T + CALIB.velo_to_rect[:3, 3]
    uvw = rect @ CALIB.P2[:, :3].T + CALIB.P2[:, 3]
    u, v = uvw[..., 0] / uvw[..., 2], uvw[..., 1] / uvw[..., 2]
    for k in (0, 1):  # wholly in view: the bounding box of the corners, not truncated
        np.testing.assert_allclose(bbox[k], [u[k].min(), v[k].min(), u[k].max(), v[k].max()], atol=1e-9)
        assert truncation[k] == 0.0
    assert 0.2 < truncation[2] < 1.0 and bbox[2, 0] == 0.0  # to the left, cut by the image's left edge
    assert truncation[3] == 1.0 and (bbox[3] == 0).all()  # behind the camera


def test_kitti_evaluator_runs_on_procedural_streets(data):
    from eon.eval.kitti import gt_frame_from_annotations, kitti_eval

    gts = [gt_frame_from_annotations(data.frame_annotations(i)) for i in range(2)]
    dets = [{**g, "score": np.linspace(0.9, 0.5, len(g["name"]))} for g in gts]
    result = kitti_eval(gts, dets)
    levels = np.concatenate([data.frame_annotations(i).difficulty for i in range(2)])
    names = sum((g["name"] for g in gts), [])
    n = sum(1 for t, lv in zip(names, levels) if t == "Car" and 0 <= lv <= 1)
    assert 1 < n < 41
    assert result["Car"]["3d"]["AP40"]["moderate"] == pytest.approx((n - 1) / 40 * 100)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"split": "test"}, "unknown split"),
        ({"num_scenes": -1}, "num_scenes"),
        ({"fov_deg": 0.0}, "fov_deg"),
        ({"fov_deg": 270.0}, "fov_deg"),
        ({"azimuth_resolution_deg": 0.0}, "azimuth_resolution_deg"),
        ({"dropout": 1.0}, "dropout"),
        ({"noise": float("nan")}, "noise"),
        ({"max_range": -5.0}, "max_range"),
    ],
)
def test_bad_arguments_raise_clear_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ProceduralStreet(**kwargs)


def test_bad_index_and_class():
    data = ProceduralStreet("val", 3)
    with pytest.raises(IndexError, match="out of range for 3 scenes"):
        data[3]
    with pytest.raises(IndexError, match="out of range"):
        data.frame_annotations(-1)
    with pytest.raises(ValueError, match="unknown class index 5"):
        build_object(5, np.random.default_rng(0))
