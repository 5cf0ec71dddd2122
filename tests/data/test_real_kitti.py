"""KITTI reader on the real frame 000134: boxes vs lidar points, exact camera<->lidar, difficulty, errors."""

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from eon.data.readers.kitti import (
    KITTI_CLASSES,
    KittiDataset,
    camera_to_lidar_boxes,
    difficulty,
    fov_mask,
    lidar_to_camera_boxes,
    observation_angle,
    read_calib,
    read_label,
    read_velodyne,
)
from eon.geometry.boxes import box_corners, points_in_boxes


@pytest.fixture(scope="module")
def root(real_sample) -> Path:
    """The KITTI sample: <root>/training holds frame 000134."""
    return real_sample("kitti/training/velodyne/000134.bin").parents[2]


@pytest.fixture(scope="module")
def frame(root):
    return read_label(root / "training" / "label_2" / "000134.txt"), read_calib(root / "training" / "calib" / "000134.txt")


def test_every_labelled_box_contains_lidar_points(root):
    dataset = KittiDataset(root)
    scene = dataset[0]
    names = [KITTI_CLASSES[i] for i in scene["gt", "labels"]]
    assert sorted(set(names)) == ["Car", "Cyclist", "Pedestrian"]
    assert (names.count("Car"), names.count("Cyclist"), names.count("Pedestrian")) == (3, 5, 7)
    assert scene["points"].shape == (19097, 3) and scene["point_features"].shape == (19097, 1)
    counts = points_in_boxes(scene["points"], scene["gt", "boxes"]).sum(0)
    assert (counts > 0).all(), counts.tolist()
    annotations = dataset.frame_annotations(0)
    assert annotations.dontcare_bbox2d.shape == (2, 4)
    assert annotations.objects.types.count("DontCare") == 2



def test_observation_angle_matches_the_labels_alpha(frame):
    objects, _ = frame
    cared = np.array([t != "DontCare" for t in objects.types])
    alpha = observation_angle(objects.location, objects.rotation_y)
    assert np.abs(np.remainder(alpha - objects.alpha + math.pi, 2 * math.pi) - math.pi)[cared].max() < 0.02  # labels: 2 decimals

def test_camera_lidar_round_trip_is_exact(frame):
    objects, calib = frame
    cared = np.array([t != "DontCare" for t in objects.types])
    boxes = camera_to_lidar_boxes(objects.location, objects.dims_hwl, objects.rotation_y, calib)
    location, dims, ry = lidar_to_camera_boxes(boxes, calib)
    np.testing.assert_allclose(location[cared], objects.location[cared], atol=1e-6)
    np.testing.assert_allclose(dims[cared], objects.dims_hwl[cared], atol=1e-6)
    assert np.abs(np.remainder(ry - objects.rotation_y + math.pi, 2 * math.pi) - math.pi)[cared].max() < 1e-6

    rng = np.random.default_rng(0)  # and lidar -> camera -> lidar on arbitrary boxes
    random = np.concatenate(
        [rng.uniform(-20, 20, (50, 3)), rng.uniform(0.3, 5, (50, 3)), rng.uniform(-math.pi, math.pi, (50, 1))], 1
    )
    again = camera_to_lidar_boxes(*lidar_to_camera_boxes(random, calib), calib)
    np.testing.assert_allclose(again[:, :6], random[:, :6], atol=1e-6)
    assert np.abs(np.remainder(again[:, 6] - random[:, 6] + math.pi, 2 * math.pi) - math.pi).max() < 1e-6


def test_yaw_is_minus_rotation_y_minus_half_pi_up_to_the_calib_tilt(frame):
    objects, calib = frame
    boxes = camera_to_lidar_boxes(objects.location, objects.dims_hwl, objects.rotation_y, calib)
    ideal = -objects.rotation_y - math.pi / 2
    assert np.abs(np.remainder(boxes[:, 6] - ideal + math.pi, 2 * math.pi) - math.pi).max() < 0.01


def test_lidar_box_corners_match_the_devkit_camera_corners(frame):
    """Independent: the devkit's corners (R_y(ry), y from 0 up to -h) mapped into the lidar frame."""
    objects, calib = frame
    boxes = camera_to_lidar_boxes(objects.location, objects.dims_hwl, objects.rotation_y, calib)
    to_velo = np.linalg.inv(
        np.vstack([np.hstack([calib.R0_rect, np.zeros((3, 1))]), [0, 0, 0, 1]]) @ np.vstack([calib.Tr_velo_to_cam, [0, 0, 0, 1]])
    )
    ours = box_corners(torch.from_numpy(boxes)).numpy()
    for k, kind in enumerate(objects.types):
        if kind == "DontCare":
            continue
        h, w, l = objects.dims_hwl[k]
        x = np.array([1, 1, -1, -1, 1, 1, -1, -1]) * l / 2
        y = np.array([0, 0, 0, 0, -h, -h, -h, -h])
        z = np.array([1, -1, -1, 1, 1, -1, -1, 1]) * w / 2
        c, s = math.cos(objects.rotation_y[k]), math.sin(objects.rotation_y[k])
        camera = np.stack([c * x + s * z, y, -s * x + c * z], 1) + objects.location[k]
        theirs = camera @ to_velo[:3, :3].T + to_velo[:3, 3]
        nearest = np.linalg.norm(ours[k][:, None] - theirs[None], axis=-1).min(1)
        assert nearest.max() < 0.05, (kind, nearest.max())  # only the calib's tilt separates them


def test_difficulty_levels(frame):
    objects, _ = frame
    levels = difficulty(objects)
    # line 1: Car, truncation 0, occlusion 0, 2D height 99.9 px -> easy; line 14: truncation 0.43 -> hard
    assert levels[0] == 0 and levels[13] == 2
    assert (levels[-2:] == -1).all()  # DontCare
    objects.bbox2d[0, 3] = objects.bbox2d[0, 1] + 30  # 30 px high: moderate at best
    objects.occluded[1], objects.truncated[2] = 3, 0.6  # fully occluded / too truncated: unknown
    levels = difficulty(objects)
    assert levels[0] == 1 and levels[1] == -1 and levels[2] == -1


def test_fov_crop(frame, root):
    _, calib = frame
    points = read_velodyne(root / "training" / "velodyne" / "000134.bin")
    assert fov_mask(points, calib).mean() > 0.99  # the sample is already cropped to the camera view
    behind = points.copy()
    behind[:, 0] = -behind[:, 0]
    assert not fov_mask(behind, calib).any()
    assert len(KittiDataset(root, fov_crop=True)[0]["points"]) > 0.99 * len(points)


def test_bad_files_are_reported_by_name(tmp_path, root):
    copy = tmp_path / "kitti"
    shutil.copytree(root, copy)
    frame = copy / "training"
    for sub in ("velodyne", "calib", "label_2"):  # the copied fixture is read-only
        for path in (frame / sub).iterdir():
            path.chmod(0o644)
    velodyne = frame / "velodyne" / "000134.bin"
    velodyne.write_bytes(velodyne.read_bytes()[:-6])
    with pytest.raises(ValueError, match="000134.bin: size .* not a positive multiple of the 16-byte record"):
        KittiDataset(copy)[0]

    calib = frame / "calib" / "000134.txt"
    text = calib.read_text()
    calib.write_text("\n".join(ln for ln in text.splitlines() if not ln.startswith("Tr_velo_to_cam")))
    with pytest.raises(ValueError, match="calib/000134.txt: KITTI calib has no Tr_velo_to_cam entry"):
        read_calib(calib)
    calib.unlink()
    with pytest.raises(ValueError, match="calib/000134.txt: cannot read KITTI calib file"):
        read_calib(calib)

    label = frame / "label_2" / "000134.txt"
    label.write_text("Car 0.00 0 -1.33 333.28 177.65 489.60 277.55 1.50\n")
    with pytest.raises(ValueError, match="label_2/000134.txt:1: expected 15 fields per object, got 9"):
        read_label(label)
