"""Scan2CAD boxes on the real sample scene0470_00, the PLY reader, and `prepare_scannet`."""

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from eon.data.classes import SCAN2CAD_CLASSES, SYMMETRY_INFINITE, SYMMETRY_NONE, SYMMETRY_TWO_FOLD
from eon.data.readers.prepare import default_splits_dir, prepare_scannet
from eon.data.readers.scan2cad import (
    ShapeNetClassMap,
    ScanNetScan2CAD,
    load_scan2cad_annotations,
    scan2cad_boxes,
    scan2cad_mean_sizes,
)
from eon.data.io.ply import read_ply_vertices
from eon.geometry.boxes import points_in_boxes, points_to_box_frame


@pytest.fixture(scope="module")
def splits() -> Path:
    """The dataset metadata folder (../shared/data/splits or $EON_SPLITS); skips the tests that
    need it when it is absent (the PLY reader and JSON tests need none and always run)."""
    path = default_splits_dir()
    if not (path / "shapenet_taxonomy.json").exists():
        pytest.skip(f"dataset metadata not found at {path} (set EON_SPLITS)")
    return path


@pytest.fixture(scope="module")
def ply(real_sample) -> Path:
    return real_sample("scan2cad/scene0470_00_vh_clean_2.ply")


@pytest.fixture(scope="module")
def annotation_file(real_sample) -> Path:
    return real_sample("scan2cad/scene0470_00_annotation.json")


@pytest.fixture(scope="module")
def class_map(splits):
    return ShapeNetClassMap(splits / "shapenet_taxonomy.json")


@pytest.fixture(scope="module")
def sample(class_map, ply, annotation_file):
    entry = load_scan2cad_annotations(annotation_file)["scene0470_00"]
    xyz, rgb = read_ply_vertices(ply)
    boxes, labels, symmetry = scan2cad_boxes(entry, class_map, source=str(annotation_file))
    return entry, xyz, rgb, boxes, labels, symmetry


def test_sample_has_seven_boxes_with_classes_and_symmetry(sample):
    entry, xyz, rgb, boxes, labels, symmetry = sample
    assert xyz.shape == (67465, 3) and rgb.shape == (67465, 3) and rgb.dtype == np.uint8
    names = sorted(SCAN2CAD_CLASSES[i] for i in labels)
    assert names == ["chair"] * 5 + ["table", "trash_bin"]
    expected = {"chair": SYMMETRY_NONE, "table": SYMMETRY_INFINITE, "trash_bin": SYMMETRY_TWO_FOLD}
    assert [expected[SCAN2CAD_CLASSES[i]] for i in labels] == symmetry.tolist()


def test_every_box_holds_hundreds_to_thousands_of_vertices(sample):
    _, xyz, _, boxes, _, _ = sample
    counts = points_in_boxes(torch.from_numpy(xyz), torch.from_numpy(boxes).float()).sum(0)
    assert ((counts >= 300) & (counts <= 10000)).all(), counts.tolist()


def _reference_box(entry, model):
    """Independent: scipy quaternions, box centre and front (-z CAD) heading in scan coordinates."""
    def matrix(trs):
        w, x, y, z = trs["rotation"]
        m = np.eye(4)
        m[:3, :3] = Rotation.from_quat([x, y, z, w]).as_matrix() @ np.diag(trs["scale"])
        m[:3, 3] = trs["translation"]
        return m

    cad_to_scan = np.linalg.inv(matrix(entry["trs"])) @ matrix(model["trs"])
    centre = (cad_to_scan @ np.array([*model["center"], 1.0]))[:3]
    front = cad_to_scan[:3, :3] @ np.array([0.0, 0.0, -1.0])
    return centre, math.atan2(front[1], front[0])


def test_centres_and_yaws_match_the_annotation_rotation(sample):
    entry, _, _, boxes, _, _ = sample
    for box, model in zip(boxes, entry["aligned_models"]):
        centre, yaw = _reference_box(entry, model)
        np.testing.assert_allclose(box[:3], centre, atol=1e-9)
        assert abs(math.remainder(box[6] - yaw, 2 * math.pi)) < 1e-9


def test_chairs_face_their_box_front(sample):
    """The seat back (upper part of the chair) lies behind the front: at local -x of the box."""
    _, xyz, _, boxes, labels, _ = sample
    chairs = torch.from_numpy(boxes[labels == SCAN2CAD_CLASSES.index("chair")]).float()
    points = torch.from_numpy(xyz)
    local = points_to_box_frame(points, chairs)  # [P,K,3]
    inside = points_in_boxes(points, chairs)
    for k in range(chairs.shape[0]):
        mine = local[inside[:, k], k]
        upper = mine[mine[:, 2] > 0.2 * chairs[k, 5]]
        assert upper[:, 0].mean() < -0.2 * (chairs[k, 3] / 2), f"chair {k}: seat back not behind the front"


def test_axis_alignment_moves_boxes_with_the_points(sample, class_map):
    entry, xyz, _, boxes, _, _ = sample
    angle = 0.5
    align = np.eye(4)
    align[:2, :2] = [[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]]
    align[:3, 3] = [1.0, -2.0, 0.3]
    moved, _, _ = scan2cad_boxes(entry, class_map, align)
    np.testing.assert_allclose(moved[:, :3], boxes[:, :3] @ align[:3, :3].T + align[:3, 3], atol=1e-9)
    np.testing.assert_allclose(moved[:, 3:6], boxes[:, 3:6], atol=1e-9)
    yaw_shift = np.remainder(moved[:, 6] - boxes[:, 6] - angle + math.pi, 2 * math.pi) - math.pi
    np.testing.assert_allclose(yaw_shift, 0.0, atol=1e-9)
    aligned = xyz.astype(np.float64) @ align[:3, :3].T + align[:3, 3]
    before = points_in_boxes(torch.from_numpy(xyz).double(), torch.from_numpy(boxes)).sum(0)
    after = points_in_boxes(torch.from_numpy(aligned), torch.from_numpy(moved)).sum(0)
    assert (before - after).abs().max() <= 2  # only float rounding on box faces


def test_annotations_accept_a_list_or_one_entry(tmp_path, annotation_file):
    entry = json.loads(annotation_file.read_text())[0]
    single = tmp_path / "single.json"
    single.write_text(json.dumps(entry))
    assert list(load_scan2cad_annotations(single)) == ["scene0470_00"]
    assert list(load_scan2cad_annotations(annotation_file)) == ["scene0470_00"]


def test_malformed_json_names_the_file(tmp_path):
    bad = tmp_path / "full_annotations.json"
    bad.write_text('[{"id_scan": "scene0470_00", ')
    with pytest.raises(ValueError, match="full_annotations.json.*malformed JSON"):
        load_scan2cad_annotations(bad)


def test_unknown_synset_is_an_error_and_other_categories_are_others(class_map, annotation_file):
    entry = json.loads(annotation_file.read_text())[0]
    entry["aligned_models"][0]["catid_cad"] = "99999999"
    with pytest.raises(ValueError, match="annotation.json.*unknown ShapeNet synset '99999999'"):
        scan2cad_boxes(entry, class_map, source="annotation.json")
    entry["aligned_models"][0]["catid_cad"] = "03636649"  # lamp: not one of the nine classes
    _, labels, _ = scan2cad_boxes(entry, class_map)
    assert SCAN2CAD_CLASSES[labels[0]] == "others"
    entry["aligned_models"][0]["sym"] = "__SYM_MIRROR"
    with pytest.raises(ValueError, match="unknown symmetry '__SYM_MIRROR'"):
        scan2cad_boxes(entry, class_map)


def test_ply_reader_ascii_binary_big_endian_agree_and_truncation_is_reported(tmp_path):
    xyz = np.array([[0.5, -1.25, 2.0], [3.0, 4.0, -5.5]], dtype=np.float32)
    rgb = np.array([[1, 2, 3], [250, 251, 252]], dtype=np.uint8)
    header = "ply\nformat {fmt} 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n" \
        "property uchar red\nproperty uchar green\nproperty uchar blue\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n"
    rows = "".join(f"{a} {b} {c} {r} {g} {bl}\n" for (a, b, c), (r, g, bl) in zip(xyz, rgb))
    (tmp_path / "a.ply").write_text(header.format(fmt="ascii") + rows)
    for fmt, order in (("binary_little_endian", "<"), ("binary_big_endian", ">")):
        table = np.zeros(2, dtype=[("x", order + "f4"), ("y", order + "f4"), ("z", order + "f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")])
        for i, name in enumerate("xyz"):
            table[name] = xyz[:, i]
        for i, name in enumerate("rgb"):
            table[name] = rgb[:, i]
        (tmp_path / f"{fmt}.ply").write_bytes(header.format(fmt=fmt).encode() + table.tobytes())
    for name in ("a.ply", "binary_little_endian.ply", "binary_big_endian.ply"):
        got_xyz, got_rgb = read_ply_vertices(tmp_path / name)
        np.testing.assert_array_equal(got_xyz, xyz)
        np.testing.assert_array_equal(got_rgb, rgb)
    truncated = tmp_path / "truncated.ply"
    truncated.write_bytes((tmp_path / "binary_little_endian.ply").read_bytes()[:-5])
    with pytest.raises(ValueError, match="truncated.ply: truncated PLY"):
        read_ply_vertices(truncated)
    (tmp_path / "not.ply").write_bytes(b"hello")
    with pytest.raises(ValueError, match="not.ply: not a PLY file"):
        read_ply_vertices(tmp_path / "not.ply")


def _fake_scans(tmp_path, ply, annotation_file):
    """A ScanNet scans folder with the real scene0470_00 and a broken copy scene0471_00."""
    scans = tmp_path / "scans"
    (scans / "scene0470_00").mkdir(parents=True)
    (scans / "scene0471_00").mkdir()
    shutil.copy(ply, scans / "scene0470_00" / ply.name)
    (scans / "scene0471_00" / "scene0471_00_vh_clean_2.ply").write_bytes(ply.read_bytes()[:100_000])
    entry = json.loads(annotation_file.read_text())[0]
    broken = dict(entry, id_scan="scene0471_00")
    annotation = tmp_path / "full_annotations.json"
    annotation.write_text(json.dumps([entry, broken]))
    return scans, annotation


def test_prepare_goes_on_past_a_broken_scene_and_restarts(tmp_path, ply, annotation_file, splits):
    scans, annotation = _fake_scans(tmp_path, ply, annotation_file)
    out = tmp_path / "prepared"
    report = prepare_scannet(scans, annotation, out, splits, progress=False)
    assert report.written == ["scene0470_00"]
    assert list(report.failed) == ["scene0471_00"]
    assert "scene0471_00_vh_clean_2.ply: truncated PLY" in report.failed["scene0471_00"]
    assert "1 written, 0 already done, 1 failed" in str(report) and "scene0471_00" in str(report)
    assert sorted(p.name for p in out.glob("*.npz")) == ["scene0470_00.npz"]  # no temp files left

    again = prepare_scannet(scans, annotation, out, splits, progress=False)
    assert again.written == [] and again.skipped == ["scene0470_00"]
    # a prepared file cut short (a kill mid-copy, a full disk) is prepared again, not counted as done
    whole = (out / "scene0470_00.npz").read_bytes()
    (out / "scene0470_00.npz").write_bytes(whole[: len(whole) // 2])
    redone = prepare_scannet(scans, annotation, out, splits, progress=False)
    assert redone.written == ["scene0470_00"] and (out / "scene0470_00.npz").read_bytes() == whole
    empty = tmp_path / "no_scans"
    empty.mkdir()
    with pytest.raises(ValueError, match="no ScanNet scans found"):
        prepare_scannet(empty, annotation, out, splits, progress=False)

    dataset = ScanNetScan2CAD(out, "train")  # scene0470_00 is in the Scan2CAD train list
    assert len(dataset) == 1 and len(ScanNetScan2CAD(out, "val")) == 0
    scene = dataset[0]
    assert scene["points"].shape == (67465, 3) and scene["point_features"].shape == (67465, 3)
    assert scene["gt", "boxes"].shape == (7, 7)
    counts = torch.bincount(scene["instance"] + 1, minlength=8)[1:]
    assert (counts >= 300).all(), counts.tolist()


def test_prepare_applies_the_axis_alignment_to_points_and_boxes(tmp_path, ply, annotation_file, splits):
    scans, annotation = _fake_scans(tmp_path, ply, annotation_file)
    shutil.rmtree(scans / "scene0471_00")
    (scans / "scene0470_00" / "scene0470_00.txt").write_text(
        "sceneType = Apartment\naxisAlignment = 0 -1 0 2.5 1 0 0 -1.0 0 0 1 0.1 0 0 0 1\n"
    )
    out = tmp_path / "prepared"
    prepare_scannet(scans, annotation, out, splits, progress=False)
    scene = ScanNetScan2CAD(out)[0]
    xyz, _ = read_ply_vertices(ply)
    np.testing.assert_allclose(scene["points"][:, 0].numpy(), -xyz[:, 1] + 2.5, atol=1e-5)
    counts = torch.bincount(scene["instance"] + 1, minlength=8)[1:]
    assert (counts >= 300).all(), counts.tolist()


def test_mean_sizes_follow_our_box_axes(sample, splits):
    """dx is the front axis: thin for displays and bookshelves, and the sample trash bin agrees."""
    _, _, _, boxes, labels, _ = sample
    means = scan2cad_mean_sizes(splits / "scan2cad" / "mean_size.npy")
    assert means.shape == (10, 3)
    for name in ("display", "bookshelf"):
        row = means[SCAN2CAD_CLASSES.index(name)]
        assert row[0] < 0.5 * row[1], name
    trash = SCAN2CAD_CLASSES.index("trash_bin")
    box = boxes[labels == trash][0]
    assert (box[3] < box[4]) == bool(means[trash, 0] < means[trash, 1])
