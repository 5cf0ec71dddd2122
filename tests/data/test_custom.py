"""Your own data (eon.data.readers.custom): the label and classes formats, frames and units, and
`prepare_custom`'s checks, restarts and summary, on small hand-made clouds."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from eon.cli import main
from eon.data.classes import SYMMETRY_FOUR_FOLD, SYMMETRY_INFINITE, SYMMETRY_NONE, SYMMETRY_TWO_FOLD
from eon.eval.folders import evaluate_label_folders
from eon.data.readers.custom import (
    CustomDataset,
    boxes_from_scene,
    boxes_to_scene,
    parse_labels,
    points_from_scene,
    points_to_scene,
    prepare_custom,
    read_classes,
    read_labels,
    write_cloud,
    write_labels,
)
from eon.data.io.pointcloud import read_point_cloud
from eon.geometry.boxes import points_in_boxes

CLASSES = ("chair", "table", "lamp")


def test_label_file_round_trip_with_comments_and_scores(tmp_path):
    boxes = np.array([[1.25, -0.5, 0.45, 0.5, 0.48, 0.9, 1.5708], [-2.0, 3.0, 0.37, 1.6, 0.8, 0.74, -3.0]])
    path = write_labels(tmp_path / "a.txt", boxes, [0, 1], CLASSES, header="CLASS CX CY CZ DX DY DZ YAW")
    text = path.read_text()
    assert text.splitlines() == ["# CLASS CX CY CZ DX DY DZ YAW",
                                 "chair 1.250000 -0.500000 0.450000 0.500000 0.480000 0.900000 1.570800",
                                 "table -2.000000 3.000000 0.370000 1.600000 0.800000 0.740000 -3.000000"]
    back = read_labels(path, CLASSES)
    np.testing.assert_array_equal(back.boxes, boxes)
    assert back.labels.tolist() == [0, 1] and back.lines == [2, 3] and np.isnan(back.scores).all()

    # hand-written: blank lines, comments (whole-line and trailing), tabs; a score column is allowed
    path.write_text("\n# my room\nlamp\t0 0 1  0.3 0.3 1.5 0   # by the door\n\nchair 1 1 0.45 0.5 0.5 0.9 0 0.75\n")
    back = read_labels(path, CLASSES)
    assert back.labels.tolist() == [2, 0] and back.lines == [3, 5]
    np.testing.assert_array_equal(back.scores[1:], [0.75])
    scored = write_labels(tmp_path / "p.txt", back.boxes, back.labels, CLASSES, scores=[0.5, 0.25])
    assert read_labels(scored, CLASSES, need_scores=True).scores.tolist() == [0.5, 0.25]
    assert write_labels(tmp_path / "empty.txt", np.zeros((0, 7)), [], CLASSES).read_text() == ""
    assert len(read_labels(tmp_path / "empty.txt", CLASSES).boxes) == 0


def test_every_bad_label_line_is_one_problem_naming_file_and_line(tmp_path):
    path = tmp_path / "scene.txt"
    path.write_text("\n".join([
        "chair 0 0 0.45 0.5 0.5 0.9 0",      # 1: good
        "chiar 0 0 0.45 0.5 0.5 0.9 0",      # 2: misspelt class
        "sofa 0 0 0.45 0.5 0.5 0.9 0",       # 3: class not in the file
        "chair 0 0 0.45 0.5 0.5 0.9",        # 4: 7 values
        "chair 0 0 x 0.5 0.5 0.9 0",         # 5: not a number
        "chair 0 nan 0.45 0.5 0.5 0.9 0",    # 6: NaN
        "table 0 0 0.45 0 0.5 0.9 0",        # 7: zero size
        "table 0 0 0.45 1 -0.5 0.9 0",       # 8: negative size
        "chair 0 0 0.45 0.5 0.5 0.9 0 inf",  # 9: infinite score
    ]) + "\n")
    parsed = parse_labels(path, CLASSES)
    assert parsed.lines == [1] and parsed.labels.tolist() == [0]
    expected = [
        "2: unknown class 'chiar' (did you mean 'chair'?); the classes file has chair, table, lamp",
        "3: unknown class 'sofa'; the classes file has chair, table, lamp",
        "4: expected 8 values: CLASS CX CY CZ DX DY DZ YAW (and optionally a SCORE); got 7",
        "5: cz 'x' is not a number",
        "6: cy is nan (NaN/inf)",
        "7: degenerate box: size 0 x 0.5 x 0.9 (DX, DY and DZ must be > 0)",
        "8: degenerate box: size 1 x -0.5 x 0.9 (DX, DY and DZ must be > 0)",
        "9: score is inf (NaN/inf)",
    ]
    assert parsed.problems == [f"{path}:{line}" for line in expected]
    with pytest.raises(ValueError, match=rf"{path}:2: unknown class 'chiar'"):
        read_labels(path, CLASSES)
    path.write_text("chair 0 0 0.45 0.5 0.5 0.9 0\n")
    with pytest.raises(ValueError, match=rf"{path}:1: expected 9 values: CLASS CX CY CZ DX DY DZ YAW SCORE; got 8"):
        read_labels(path, CLASSES, need_scores=True)
    path.write_bytes(b"chair \xff\xfe")
    with pytest.raises(ValueError, match="scene.txt: not a text file"):
        read_labels(path, CLASSES)


def test_classes_file_symmetry_words_and_errors(tmp_path):
    path = tmp_path / "classes.txt"
    path.write_text("# name symmetry\nchair\ntable 2-fold\nbox 4-fold\nbin round\nlamp none\n")
    names, symmetry = read_classes(path)
    assert names == ("chair", "table", "box", "bin", "lamp")
    assert symmetry == ("none", "2-fold", "4-fold", "round", "none")
    for text, message in [
        ("chair\ntable 3-fold\n", r"classes.txt:2: unknown symmetry '3-fold' for class 'table'; use one of none, 2-fold, 4-fold, round"),
        ("chair\n\ntable\nchair\n", r"classes.txt:4: class 'chair' is listed twice \(first on line 1\)"),
        ("chair none extra\n", r"classes.txt:1: expected NAME \[SYMMETRY\], got 3 words"),
        ("# nothing\n", r"classes.txt: no classes"),
    ]:
        path.write_text(text)
        with pytest.raises(ValueError, match=message):
            read_classes(path)
    with pytest.raises(ValueError, match="missing.txt: no such classes file"):
        read_classes(tmp_path / "missing.txt")


def test_y_up_millimetres_map_onto_the_scene_frame():
    """y up: (x, y, z) -> (x, -z, y), a proper rotation taking +y to +z, so a box keeps its sizes
    and yaw; its heading (cos, 0, -sin yaw) becomes (cos, sin, 0). Units scale to metres."""
    yaw = 0.7
    box_file = np.array([[1000.0, 450.0, -2000.0, 500.0, 400.0, 900.0, yaw]])  # y up, mm; DZ = height along y
    box = boxes_to_scene(box_file, "y", "mm")
    np.testing.assert_allclose(box, [[1.0, 2.0, 0.45, 0.5, 0.4, 0.9, yaw]])
    heading_file = np.array([[math.cos(yaw), 0.0, -math.sin(yaw)]])
    np.testing.assert_allclose(points_to_scene(heading_file, "y", "m"), [[math.cos(yaw), math.sin(yaw), 0.0]], atol=1e-7)
    # points inside the box along its own axes (file frame) are inside the converted box
    rng = np.random.default_rng(0)
    local = rng.uniform(-0.49, 0.49, (200, 3)) * box_file[0, 3:6]  # (front, side, up) offsets
    side = np.array([math.sin(yaw), 0.0, math.cos(yaw)])  # +y of the box turned about +y: (sin, 0, cos)
    file_points = box_file[0, :3] + local[:, :1] * heading_file + local[:, 1:2] * side + local[:, 2:3] * [0, 1, 0]
    inside = points_in_boxes(torch.from_numpy(points_to_scene(file_points, "y", "mm")).double(), torch.from_numpy(box))
    assert inside.all()
    np.testing.assert_allclose(points_from_scene(points_to_scene(file_points, "y", "mm"), "y", "mm"), file_points,
                               rtol=1e-6, atol=1e-3)
    np.testing.assert_allclose(boxes_from_scene(box, "y", "mm"), box_file)
    np.testing.assert_allclose(boxes_to_scene(box_file, "z", "cm")[0, :6], box_file[0, :6] / 100)


# ---------------------------------------------------------------------------------------------
# prepare


def _room(rng, boxes, points_per_box=60, background=300):
    """Points [N,3]: a floor (5 cm under the boxes) plus ``points_per_box`` points inside each box [K,7] (scene frame)."""
    parts = [np.c_[rng.uniform(-3, 3, (background, 2)), np.full(background, -0.05)]]  # floor under the boxes
    for cx, cy, cz, dx, dy, dz, yaw in boxes:
        local = rng.uniform(-0.45, 0.45, (points_per_box, 3)) * [dx, dy, dz]
        c, s = math.cos(yaw), math.sin(yaw)
        parts.append(np.c_[cx + c * local[:, 0] - s * local[:, 1], cy + s * local[:, 0] + c * local[:, 1], cz + local[:, 2]])
    return np.concatenate(parts).astype(np.float32)


BOXES = np.array([[1.0, 0.5, 0.45, 0.5, 0.5, 0.9, 0.3], [-1.0, -1.0, 0.37, 1.4, 0.8, 0.74, 2.0]])


@pytest.fixture
def dataset(tmp_path):
    """A good three-scene dataset (npy, ply, bin) in the layout: (root, {scene: points})."""
    rng = np.random.default_rng(1)
    root = tmp_path / "data"
    (root / "points").mkdir(parents=True)
    (root / "classes.txt").write_text("chair\ntable 2-fold\nlamp round\n")
    clouds = {}
    for name, suffix in (("a", ".npy"), ("b", ".ply"), ("c", ".bin")):
        clouds[name] = _room(rng, BOXES)
        write_cloud(root / "points" / f"{name}{suffix}", clouds[name])
        write_labels(root / "labels" / f"{name}.txt", BOXES, [0, 1], CLASSES)
    return root, clouds


def _prepare(root, out, *extra):
    return prepare_custom(root / "points", root / "labels", out, progress=False, **dict(extra))


def test_prepared_scenes_are_the_labelled_clouds_and_the_summary_counts_them(dataset, tmp_path):
    root, clouds = dataset
    report = _prepare(root, tmp_path / "prep")
    assert report.written == ["a", "b", "c"] and not report.problems and not report.failed
    scenes = CustomDataset(tmp_path / "prep")
    assert scenes.classes == CLASSES and scenes.scenes == ["a", "b", "c"]
    for i, name in enumerate("abc"):
        scene = scenes[i]
        np.testing.assert_allclose(scene["points"].numpy(), clouds[name], atol=1e-6)
        np.testing.assert_allclose(scene["gt", "boxes"].numpy(), BOXES, atol=1e-6)
        assert scene["gt", "labels"].tolist() == [0, 1]
        assert scene["gt", "symmetry"].tolist() == [SYMMETRY_NONE, SYMMETRY_TWO_FOLD]
        assert (scene["instance"] >= 0).sum() == 120  # 60 points inside each box
    assert scenes[2]["point_features"].shape == (len(clouds["c"]), 1)  # .bin: x y z intensity
    info = json.loads((tmp_path / "prep" / "dataset.json").read_text())
    assert info["classes"] == list(CLASSES) and info["symmetry"] == ["none", "2-fold", "round"]
    np.testing.assert_allclose(info["mean_sizes"], [BOXES[0, 3:6], BOXES[1, 3:6], [1, 1, 1]])
    assert info["objects"] == {"chair": 3, "table": 3, "lamp": 0}
    text = report.summary()
    assert "3 scenes prepared" in text and "no split files; fewer than 5 scenes, so val = train" in text
    assert [line.split()[:6] for line in text.splitlines() if line.startswith(("chair", "table"))] == [
        ["chair", "none", "3", "60", "60", "60"], ["table", "2-fold", "3", "60", "60", "60"]]
    assert (tmp_path / "prep" / "val.txt").read_text().split() == ["a", "b", "c"]


def test_prepare_names_every_problem_by_file_and_line_and_writes_only_good_scenes(dataset, tmp_path, capsys):
    root, clouds = dataset
    pts, lab = root / "points", root / "labels"
    np.save(pts / "empty.npy", np.zeros((0, 3), np.float32))
    write_labels(lab / "empty.txt", BOXES, [0, 1], CLASSES)
    with open(lab / "empty.txt", "a") as f:  # a bad line too: reported with the cloud's problem
        f.write("sofa 0 0 0 1 1 1 0\n")
    nan = clouds["a"].copy()
    nan[5, 2] = np.nan
    np.save(pts / "nan.npy", nan)
    write_labels(lab / "nan.txt", BOXES, [0, 1], CLASSES)
    np.save(pts / "bad_lines.npy", clouds["a"])
    (lab / "bad_lines.txt").write_text("chair 1 0.5 0.45 0.5 0.5 0.9 0.3\nstool 0 0 0 1 1 1 0\ntable 0 0 0.4 1 0 1 0\n")
    np.save(pts / "far_box.npy", clouds["a"])
    (lab / "far_box.txt").write_text("# a box away from every point\nchair 1 0.5 0.45 0.5 0.5 0.9 0.3\n"
                                     "table 9 9 0.4 1 1 1 0\n")
    np.save(pts / "binary.npy", clouds["a"])
    (lab / "binary.txt").write_bytes(b"\x89PNG\r\n")
    np.save(pts / "unlabelled.npy", clouds["a"])
    (lab / "lost.txt").write_text("")
    (pts / "notes.xyz").write_text("0 0 0\n")
    (root / "val.txt").write_text("a\nghost\n")

    report = _prepare(root, tmp_path / "prep")
    assert report.written == ["a", "b", "c"] and sorted(report.failed) == ["bad_lines", "binary", "empty", "far_box", "nan"]
    expected = [
        f"{pts / 'notes.xyz'}: not a point cloud file EON reads",
        f"{lab / 'lost.txt'}: no point cloud for scene 'lost' in {pts}",
        f"{pts / 'unlabelled.npy'}: no label file {lab / 'unlabelled.txt'} (an empty label file means a scene without objects)",
        f"{root / 'val.txt'}:2: no scene named 'ghost'",
        f"{lab / 'bad_lines.txt'}:2: unknown class 'stool'",
        f"{lab / 'bad_lines.txt'}:3: degenerate box: size 1 x 0 x 1",
        f"{lab / 'binary.txt'}: not a text file (byte 0 is not UTF-8)",
        f"{pts / 'empty.npy'}: empty point cloud (0 points)",
        f"{lab / 'empty.txt'}:3: unknown class 'sofa'",
        f"{lab / 'far_box.txt'}:3: no points of far_box.npy are inside this table box",
        f"{pts / 'nan.npy'}: 1 of 420 points have NaN/inf coordinates",
    ]
    assert len(report.problems) == len(expected)
    for line, start in zip(report.problems, expected):
        assert line.startswith(start), (line, start)
    assert sorted(p.stem for p in (tmp_path / "prep").glob("*.npz")) == ["a", "b", "c"]
    assert (tmp_path / "prep" / "val.txt").read_text().split() == ["a"]
    # no train.txt: the scenes of no other list (the failed ones are listed, but have no cache)
    assert (tmp_path / "prep" / "train.txt").read_text().split() == ["b", "bad_lines", "binary", "c", "empty", "far_box",
                                                                     "nan"]
    assert CustomDataset(tmp_path / "prep", "train").scenes == ["b", "c"]

    # the command line: every problem on its own line, then the summary; exit 1
    assert main(["prepare", "custom", "--points", str(pts), "--labels", str(lab), "--out", str(tmp_path / "prep")]) == 1
    out = capsys.readouterr().out.splitlines()
    assert out[: len(expected)] == report.problems and "11 problem(s) above" in out[len(expected)]


def test_prepare_restarts_redo_only_changes_and_keep_a_good_scene_over_a_bad_edit(dataset, tmp_path):
    root, _ = dataset
    out = tmp_path / "prep"
    _prepare(root, out)
    before = (out / "b.npz").read_bytes()
    assert _prepare(root, out).skipped == ["a", "b", "c"]

    label = root / "labels" / "b.txt"
    label.write_text(label.read_text().replace("table", "chair"))  # a good edit is picked up
    report = _prepare(root, out)
    assert report.written == ["b"] and report.skipped == ["a", "c"]
    assert CustomDataset(out)[1]["gt", "labels"].tolist() == [0, 0]
    edited = (out / "b.npz").read_bytes()

    label.write_text("chair 1 0.5 0.45 0.5 0.5 0.9 0.3\nchair 1 0.5 0.45 0.5 -1 0.9 0.3\n")  # a bad edit is refused
    report = _prepare(root, out)
    assert report.failed == {"b": [f"{label}:2: degenerate box: size 0.5 x -1 x 0.9 (DX, DY and DZ must be > 0)"]}
    assert report.kept == ["b"] and "1 of them keep their earlier good version: b" in report.summary()
    assert (out / "b.npz").read_bytes() == edited != before

    (out / "c.npz").write_bytes(b"PK\x03\x04 truncated")  # a damaged cache file is redone
    (out / "a.npz").unlink()
    report = _prepare(root, out)
    assert report.written == ["a", "c"] and report.failed.keys() == {"b"}
    # other options or classes make every scene stale
    assert _prepare(root, out, ("units", "cm")).written == ["a", "c"]
    (root / "classes.txt").write_text("chair\ntable 4-fold\nlamp round\n")
    report = _prepare(root, out)
    assert report.written == ["a", "c"] and CustomDataset(out)[0]["gt", "symmetry"].tolist() == [0, SYMMETRY_FOUR_FOLD]


def test_millimetres_read_as_metres_are_flagged_and_splits_are_read(dataset, tmp_path):
    root, clouds = dataset
    for name in "abc":
        for path in (root / "points").glob(f"{name}.*"):
            path.unlink()
        write_cloud(root / "points" / f"{name}.npz", clouds[name] * 1000)
        write_labels(root / "labels" / f"{name}.txt", boxes_from_scene(BOXES, "z", "mm"), [0, 2], CLASSES)
    (root / "train.txt").write_text("a\nb\n")
    (root / "val.txt").write_text("c\n")
    report = _prepare(root, tmp_path / "as_m")
    assert report.warnings == ["3 scene(s) look like millimetres read as metres (a.npz: the cloud spans 5763 m); "
                               "if so, rerun with --units mm"]
    report = _prepare(root, tmp_path / "as_mm", ("units", "mm"))
    assert not report.warnings and report.splits == {"train": 2, "val": 1}
    assert CustomDataset(tmp_path / "as_mm", "val")[0]["gt", "symmetry"].tolist() == [SYMMETRY_NONE, SYMMETRY_INFINITE]
    np.testing.assert_allclose(CustomDataset(tmp_path / "as_mm", "val")[0]["gt", "boxes"].numpy(), BOXES, atol=1e-6)
    assert CustomDataset(tmp_path / "as_mm", "train").scenes == ["a", "b"]


def test_evaluating_label_folders(dataset, tmp_path):
    root, _ = dataset
    labels, predictions = root / "labels", tmp_path / "predictions"
    for name in "abc":  # perfect predictions for a and b; c's table 1 m off (IoU 0)
        boxes = BOXES + ([[0, 0, 0, 0, 0, 0, 0], [1.5, 0, 0, 0, 0, 0, 0]] if name == "c" else 0)
        write_labels(predictions / f"{name}.txt", boxes, [0, 1], CLASSES, scores=[0.9, 0.8])
    results, scenes, unpredicted = evaluate_label_folders(predictions, labels)
    assert scenes == ["a", "b", "c"] and unpredicted == []
    assert results["AP@0.25"] == {"chair": 1.0, "table": pytest.approx(2 / 3), "lamp": None}
    assert results["mAP@0.5"] == pytest.approx((1 + 2 / 3) / 2)
    (predictions / "c.txt").unlink()
    results, _, unpredicted = evaluate_label_folders(predictions, labels)
    assert results["mAP@0.25"] == 1.0 and unpredicted == ["c"]

    (predictions / "x.txt").write_text("")
    with pytest.raises(ValueError, match=rf"{predictions / 'x.txt'}: no label file {labels / 'x.txt'}"):
        evaluate_label_folders(predictions, labels)
    (predictions / "x.txt").unlink()
    (predictions / "a.txt").write_text("chair 1 0.5 0.45 0.5 0.5 0.9 0.3\n")
    assert main(["eval", "--predictions", str(predictions), "--labels", str(labels)]) == 2


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_las_and_laz_clouds_round_trip(tmp_path, suffix):
    points = np.random.default_rng(0).uniform(-5, 5, (300, 3))
    write_cloud(tmp_path / f"a{suffix}", points)
    got, features = read_point_cloud(tmp_path / f"a{suffix}")
    np.testing.assert_allclose(got, points, atol=1e-4)
    assert features is None
    (tmp_path / f"bad{suffix}").write_bytes(b"LASF" + b"\0" * 20)
    with pytest.raises(ValueError, match=rf"bad{suffix}: cannot read as {suffix}"):
        read_point_cloud(tmp_path / f"bad{suffix}")


def test_the_custom_configs_need_only_data_root(dataset, tmp_path):
    from eon.config import ConfigError
    from eon.experiment import build_dataset, build_model, class_names, load_experiment

    root, _ = dataset
    _prepare(root, tmp_path / "prep", ("up_axis", "z"), ("units", "cm"))
    for name in ("custom_eon_votenet", "custom_votenet"):
        config = load_experiment(name, [f"data.root={tmp_path / 'prep'}"])
        assert config.model.num_classes == 3 and class_names(config.data) == CLASSES
        assert config.data.custom.units == "cm" and config.data.custom.mean_sizes[1] == pytest.approx(BOXES[1, 3:6] / 100)
        detector, _ = build_model(config)
        sizes = [b for n, b in detector.named_buffers() if n.endswith("mean_sizes")][0]
        np.testing.assert_allclose(sizes.numpy(), [BOXES[0, 3:6] / 100, BOXES[1, 3:6] / 100, [1, 1, 1]], rtol=1e-6)
    assert len(build_dataset(config.data, "val", train=False)) == 3
    with pytest.raises(ConfigError, match=r"data.custom.up_axis='y' but .*prep was prepared with 'z' \(prepare it again "
                                          r"with --up-axis y, or drop the setting\)"):
        load_experiment("custom_votenet", [f"data.root={tmp_path / 'prep'}", "data.custom.up_axis=y"])
    with pytest.raises(ConfigError, match="model.num_classes=10 but data.custom.classes has 2 classes"):
        load_experiment("custom_votenet", ["data.custom.classes=[a,b]", "data.custom.mean_sizes=[[1,1,1],[1,1,1]]"])
    unprepared = load_experiment("custom_votenet", [f"data.root={root}"])
    with pytest.raises(ValueError, match=rf"{root}: no dataset.json: not a folder written by `eon prepare custom`, or its prepare did not finish"):
        build_model(unprepared)


def test_scoring_a_labels_folder_against_itself_is_refused(dataset, tmp_path):
    # issue 28 item 16: `eon eval --predictions D --labels D` scored 100 mAP silently
    root, _ = dataset
    labels = root / "labels"
    link = tmp_path / "same"
    link.symlink_to(labels, target_is_directory=True)
    for predictions in (labels, link):
        with pytest.raises(ValueError, match="the predictions folder is the labels folder"):
            evaluate_label_folders(predictions, labels)


def test_a_byte_order_mark_is_not_part_of_the_first_line(dataset, tmp_path):
    root, _ = dataset  # what Windows Notepad writes in front of classes, labels and split files
    (root / "classes.txt").write_text("\ufeff# my classes\nchair\ntable 2-fold\nlamp round\n", encoding="utf-8")
    assert read_classes(root / "classes.txt") == (CLASSES, ("none", "2-fold", "round"))
    label = root / "labels" / "a.txt"
    label.write_text("\ufeff" + label.read_text(), encoding="utf-8")
    assert read_labels(label, CLASSES).labels.tolist() == [0, 1]
    (root / "val.txt").write_text("\ufeffb\n", encoding="utf-8")
    out = tmp_path / "prep"
    report = _prepare(root, out)
    assert not report.problems and report.splits == {"val": 1, "train": 2}
    assert json.loads((out / "dataset.json").read_text())["classes"] == list(CLASSES)


def test_a_prepare_killed_half_way_leaves_no_dataset_to_train_on(dataset, tmp_path, monkeypatch):
    import eon.data.readers.custom as custom

    root, _ = dataset
    out = tmp_path / "prep"
    _prepare(root, out)
    (root / "classes.txt").write_text("table 2-fold\nchair\nlamp round\n")  # another class order
    real, calls = custom._prepare_scene, []

    def killed_at_the_second_scene(*args):
        calls.append(args[0])
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args)

    monkeypatch.setattr(custom, "_prepare_scene", killed_at_the_second_scene)
    with pytest.raises(KeyboardInterrupt):
        _prepare(root, out)
    # scene a holds the new class order, b and c the old one: nothing may train on that
    with pytest.raises(ValueError, match="no dataset.json: .* or its prepare did not finish"):
        CustomDataset(out)
    assert not (out / custom.PREPARE_LOCK).exists()
    monkeypatch.setattr(custom, "_prepare_scene", real)
    report = _prepare(root, out)
    assert report.skipped == ["a"] and report.written == ["b", "c"]
    assert json.loads((out / "dataset.json").read_text())["classes"] == ["table", "chair", "lamp"]
    assert CustomDataset(out)[1]["gt", "labels"].tolist() == [1, 0]


def test_two_prepares_into_one_folder_are_refused(dataset, tmp_path):
    import subprocess
    import sys

    root, _ = dataset
    out = tmp_path / "prep"
    out.mkdir()
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from eon.locks import take_pid_lock; "
         f"assert take_pid_lock(__import__('pathlib').Path({str(out / '.prepare.lock')!r})); "
         "print('held', flush=True); time.sleep(60)"],
        stdout=subprocess.PIPE, text=True, cwd=Path(__file__).resolve().parents[2])
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(ValueError, match=rf"{out}: another `eon prepare custom` \(pid {holder.pid}\) is writing"):
            _prepare(root, out)
        assert sorted(p.name for p in out.iterdir()) == [".prepare.lock"]
    finally:
        holder.kill()
        holder.wait(10)
    assert _prepare(root, out).written == ["a", "b", "c"]  # the killed holder's lock is taken over


def test_links_file_names_splits_and_yaws_that_would_mislead_are_named(dataset, tmp_path):
    import os

    root, clouds = dataset
    points = root / "points"
    (points / "gone.ply").symlink_to(tmp_path / "nowhere.ply")
    (points / "loop.ply").symlink_to(points / "loop.ply")
    os.close(os.open(os.fsencode(points) + b"/caf\xe9.npy", os.O_CREAT | os.O_WRONLY))  # a Latin-1 name
    (root / "val.txt").write_text("b\n")
    (root / "train.txt").write_text("a\nb\nc\n")
    label = root / "labels" / "c.txt"
    label.write_text(label.read_text().replace(" 2.000000\n", " 114.591559\n"))  # 2 rad written in degrees
    report = _prepare(root, tmp_path / "prep")
    assert report.written == ["a", "b", "c"]  # the other scenes go on
    assert f"{points / 'gone.ply'}: a broken symbolic link (to {tmp_path / 'nowhere.ply'}: missing, or links that loop)" in report.problems
    assert any(p.startswith(f"{points / 'loop.ply'}: a broken symbolic link") for p in report.problems)
    assert f"{points}/caf\\xe9.npy: the file name is not valid UTF-8; rename it" in report.problems
    assert "1 scene(s) are in both train.txt and val.txt (b): validating on them measures memory, not detection" in report.warnings
    assert f"{label}:2: yaw 114.591559 is beyond 2 pi: yaw is in radians (degrees?)" in report.warnings
    assert "warning: 1 scene(s) are in both" in report.summary()


def test_split_files_say_why_a_scene_name_with_spaces_cannot_be_listed(dataset, tmp_path):
    root, _ = dataset
    (root / "points" / "a.npy").rename(root / "points" / "my room.npy")
    (root / "labels" / "a.txt").rename(root / "labels" / "my room.txt")
    (root / "val.txt").write_text("my room\n")
    report = _prepare(root, tmp_path / "prep")
    assert (f"{root / 'val.txt'}:1: 2 words (one scene name per line, a name of points/ and labels/; scene names with "
            "spaces or '#' ('my room') cannot be listed in split files: rename them)") in report.problems


def test_millimetre_clouds_with_metre_labels_are_one_line_with_the_units_hint(dataset, tmp_path):
    root, clouds = dataset
    write_cloud(root / "points" / "a.npy", clouds["a"] * 1000)
    report = _prepare(root, tmp_path / "prep")
    assert report.failed["a"] == [
        f"{root / 'points' / 'a.npy'}: no box of a.txt has a point inside, and the cloud spans "
        f"{report.failed['a'][0].split('the cloud spans ')[1].split(' m')[0]} m: is the cloud in millimetres or "
        "centimetres while the labels are in metres? Give both in one unit (--units mm|cm|m says which)"]


def test_8_bit_colours_are_flagged_at_prepare_and_refused_by_colour_training_as_by_predict(dataset, tmp_path):
    root, clouds = dataset
    rgb = np.random.default_rng(0).integers(0, 256, (len(clouds["a"]), 3)).astype(np.float32)
    np.save(root / "points" / "a.npy", np.c_[clouds["a"], rgb])
    out = tmp_path / "prep"
    report = _prepare(root, out)
    assert any(w.startswith(f"{root / 'points' / 'a.npy'}: its first 3 feature columns span [0, 255], like 8-bit RGB")
               for w in report.warnings)
    assert CustomDataset(out)[0]["point_features"].shape[1] == 3  # geometry-only models train on it
    with pytest.raises(ValueError, match=r"a.npz: RGB features must be in \[0, 1\] .* these span \[0, 255\]: divide"):
        CustomDataset(out, num_features=3)[0]
