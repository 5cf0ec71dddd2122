"""SUN RGB-D readers (mmdet3d sample, VoteNet layout round trip) and the restricted unpickler."""

import math
import os
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch

from eon.data.io.safe_pickle import UnsafePickleError, load_pickle
from eon.data.readers.scannet import read_points_bin
from eon.data.readers.sunrgbd import SUNRGBD_CLASSES, SunRGBDMMDet3D, SunRGBDVoteNet, boxes_to_votenet, votenet_to_boxes
from eon.geometry.boxes import box_corners, points_in_boxes


@pytest.fixture(scope="module")
def info_file(real_sample) -> Path:
    """The sample's info pkl; its folder holds 000017.bin."""
    return real_sample("sunrgbd/sunrgbd_000017_infos.pkl")


def test_sample_bed_and_night_stand_contain_points(info_file):
    scene = SunRGBDMMDet3D(info_file)[0]
    names = [SUNRGBD_CLASSES[i] for i in scene["gt", "labels"]]
    assert names == ["night_stand", "bed"]
    assert scene["points"].shape == (50000, 3) and scene["point_features"].shape == (50000, 3)
    counts = points_in_boxes(scene["points"], scene["gt", "boxes"]).sum(0)
    assert counts[0] > 300 and counts[1] > 5000, counts.tolist()
    # yaw is counter-clockwise: the bed box with the opposite yaw holds far fewer points
    flipped = scene["gt", "boxes"].clone()
    flipped[:, 6] = -flipped[:, 6]
    assert points_in_boxes(scene["points"], flipped).sum(0)[1] < 0.6 * counts[1]


def _rotz(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def test_votenet_rows_round_trip_and_heading_convention():
    rng = np.random.default_rng(0)
    boxes = np.concatenate(
        [rng.normal(size=(6, 3)), rng.uniform(0.2, 2.0, size=(6, 3)), rng.uniform(-math.pi, math.pi, size=(6, 1))], 1
    )
    labels = np.arange(6)
    rows = boxes_to_votenet(boxes, labels)
    np.testing.assert_allclose(rows[:, 3:6], boxes[:, 3:6] / 2)  # half sizes
    back, back_labels = votenet_to_boxes(rows)
    np.testing.assert_allclose(back, boxes, atol=1e-12)
    np.testing.assert_array_equal(back_labels, labels)
    # VoteNet's box corners: rotz(-heading) applied to the half-size corners, plus the centre
    signs = np.array([[sx, sy, sz] for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)], float)
    ours = box_corners(torch.from_numpy(back))
    for k, row in enumerate(rows):
        theirs = (signs * row[3:6]) @ _rotz(-row[6]).T + row[:3]
        assert np.abs(ours[k].numpy()[:, None] - theirs[None]).sum(-1).min(1).max() < 1e-9


def test_votenet_folder_reads_the_same_scene(tmp_path, info_file):
    reference = SunRGBDMMDet3D(info_file)[0]
    pc = read_points_bin(info_file.parent / "000017.bin", 6)
    np.savez(tmp_path / "000017_pc.npz", pc=pc)
    rows = boxes_to_votenet(reference["gt", "boxes"].double().numpy(), reference["gt", "labels"].numpy())
    np.save(tmp_path / "000017_bbox.npy", rows)
    scene = SunRGBDVoteNet(tmp_path)[0]
    torch.testing.assert_close(scene["gt", "boxes"], reference["gt", "boxes"])
    torch.testing.assert_close(scene["instance"], reference["instance"])


def test_votenet_bad_class_is_an_error():
    with pytest.raises(ValueError, match="000001_bbox.npy: class ids must be integers in"):
        votenet_to_boxes(np.array([[0, 0, 0, 1, 1, 1, 0, 12.0]]), "000001_bbox.npy")


class _Evil:
    def __reduce__(self):
        return (os.system, ("echo should-not-run",))


def test_pickle_with_a_foreign_class_is_refused_naming_file_and_class(tmp_path):
    evil = tmp_path / "evil_infos.pkl"
    evil.write_bytes(pickle.dumps({"data_list": [_Evil()]}))
    with pytest.raises(UnsafePickleError, match=r"evil_infos.pkl: pickle references (posix|os|nt)\.system"):
        load_pickle(evil)
    with pytest.raises(ValueError, match="evil_infos.pkl"):
        SunRGBDMMDet3D(evil)


def test_numpy_pickles_load_at_every_protocol_and_truncation_is_reported(tmp_path):
    data = {"a": np.arange(6, dtype=np.float32).reshape(2, 3), "s": np.int32(530), "t": (1, {2}), "d": np.dtype("f8")}
    for protocol in range(pickle.HIGHEST_PROTOCOL + 1):
        path = tmp_path / f"p{protocol}.pkl"
        path.write_bytes(pickle.dumps(data, protocol=protocol))
        loaded = load_pickle(path)
        np.testing.assert_array_equal(loaded["a"], data["a"])
        assert loaded["s"] == 530 and loaded["t"] == (1, {2}) and loaded["d"] == np.dtype("f8")
    cut = tmp_path / "cut.pkl"
    cut.write_bytes(pickle.dumps(data)[:40])
    with pytest.raises(ValueError, match="cut.pkl: corrupt or truncated pickle"):
        load_pickle(cut)


def test_real_info_pickles_load_with_the_restricted_unpickler(info_file, real_sample):
    info = load_pickle(info_file)
    assert info["metainfo"]["DATASET"] == "SUNRGBD" and int(info["data_list"][0]["images"]["CAM0"]["height"]) == 530
    assert load_pickle(real_sample("scannet/scannet_infos.pkl"))["metainfo"]["DATASET"] == "SCANNET"
