"""ScanNet 18-class mmdet3d layout on the real sample scene0000_00, point files, axis alignment."""

import pickle
from pathlib import Path

import numpy as np
import pytest
import torch

from eon.data.io.safe_pickle import load_pickle
from eon.data.readers.scannet import SCANNET18_CLASSES, ScanNetMMDet3D, read_axis_alignment, read_points_bin
from eon.geometry.boxes import points_in_boxes


@pytest.fixture(scope="module")
def info_file(real_sample) -> Path:
    """The sample's info pkl; its folder holds scene0000_00.bin."""
    return real_sample("scannet/scannet_infos.pkl")


def test_sample_boxes_contain_points_after_axis_alignment(info_file):
    scene = ScanNetMMDet3D(info_file)[0]
    boxes = scene["gt", "boxes"]
    assert scene["points"].shape == (40684, 3) and scene["point_features"].shape == (40684, 3)
    assert boxes.shape == (27, 7) and (boxes[:, 6] == 0).all()
    assert scene["gt", "labels"].max() < len(SCANNET18_CLASSES)
    assert 0.0 <= scene["point_features"].min() and scene["point_features"].max() <= 1.0
    counts = points_in_boxes(scene["points"], boxes).sum(0)
    assert (counts > 0).all(), counts.tolist()

    # the same boxes on the raw (unaligned) points hold far fewer points: the alignment matters
    raw = torch.from_numpy(read_points_bin(info_file.parent / "scene0000_00.bin", 6)[:, :3].copy())
    assert points_in_boxes(raw, boxes).sum() < 0.5 * counts.sum()


def test_data_root_and_missing_point_file(tmp_path, info_file):
    info = load_pickle(info_file)
    info["data_list"][0]["lidar_points"]["lidar_path"] = "missing.bin"
    broken = tmp_path / "infos.pkl"
    broken.write_bytes(pickle.dumps(info))
    with pytest.raises(ValueError, match="missing.bin: cannot read point file"):
        ScanNetMMDet3D(broken)[0]
    # points found under <data_root>/points/ as mmdet3d lays them out
    (tmp_path / "points").mkdir()
    (tmp_path / "points" / "missing.bin").write_bytes((info_file.parent / "scene0000_00.bin").read_bytes())
    assert ScanNetMMDet3D(broken)[0]["gt", "boxes"].shape == (27, 7)


def test_point_file_size_must_be_a_multiple_of_the_record(tmp_path):
    bad = tmp_path / "scene.bin"
    bad.write_bytes(np.zeros(13, dtype=np.float32).tobytes())
    with pytest.raises(ValueError, match="scene.bin: size 52 bytes is not a positive multiple of the 24-byte record"):
        read_points_bin(bad, 6)
    bad.write_bytes(b"")
    with pytest.raises(ValueError, match="scene.bin: size 0 bytes"):
        read_points_bin(bad, 6)
    bad.write_bytes(np.array([0, 1, np.nan, 0, 0, 0], dtype=np.float32).tobytes())
    with pytest.raises(ValueError, match="scene.bin: point file contains NaN/inf"):
        read_points_bin(bad, 6)


def test_axis_alignment_from_meta_file(tmp_path):
    meta = tmp_path / "scene0000_00.txt"
    meta.write_text("colorHeight = 968\naxisAlignment = 1 0 0 -1 0 1 0 -2 0 0 1 -3 0 0 0 1\nsceneType = Room\n")
    expected = np.eye(4)
    expected[:3, 3] = [-1, -2, -3]
    np.testing.assert_array_equal(read_axis_alignment(meta), expected)
    meta.write_text("sceneType = Room\n")
    assert read_axis_alignment(meta) is None
    meta.write_text("axisAlignment = 1 0 0\n")
    with pytest.raises(ValueError, match="scene0000_00.txt: axisAlignment must be 16 finite numbers"):
        read_axis_alignment(meta)
