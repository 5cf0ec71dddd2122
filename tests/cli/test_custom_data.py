"""Your own data, the whole loop through the command line: procedural rooms written in the custom
layout twice (z up in metres as .ply/.npy/.bin, and y up in millimetres as .ply), `eon prepare
custom`, `eon train custom_votenet` for a few steps, `eon predict` on the folders, `eon eval
--predictions`. The model is barely trained: what is checked is that every step keeps the
numbers (frames, units, boxes, scores, AP) exact."""

import json
import math
import shutil

import numpy as np
import pytest
import torch

from detectors.tiny import TINY_OVERRIDES
from eon.cli import main
from eon.data.classes import SCAN2CAD_CLASSES
from eon.data.readers.custom import (
    CustomDataset,
    boxes_to_scene,
    points_to_scene,
    read_labels,
    write_example_dataset,
    write_labels,
)
from eon.data.io.pointcloud import read_point_cloud
from eon.data.synthetic.indoor import ProceduralIndoor
from eon.eval.indoor import IndoorEvaluator
from eon.predict import load_predictor, predict

SCENES = 3


@pytest.fixture(scope="module")
def loop(tmp_path_factory):
    """Paths of the two datasets, their prepared folders and a 2-step checkpoint trained on the metre one."""
    root = tmp_path_factory.mktemp("custom")
    paths = {"m": root / "metres", "mm": root / "millimetres", "run": root / "run"}
    write_example_dataset(paths["m"], SCENES, formats=(".ply", ".npy", ".bin"))
    write_example_dataset(paths["mm"], SCENES, up_axis="y", units="mm", formats=(".ply",))
    for name, extra in (("m", []), ("mm", ["--up-axis", "y", "--units", "mm"])):
        data = paths[name]
        assert main(["prepare", "custom", "--points", str(data / "points"), "--labels", str(data / "labels"),
                     "--out", str(root / f"prepared_{name}"), *extra]) == 0
        paths[f"prepared_{name}"] = root / f"prepared_{name}"
    assert main(["train", "custom_votenet", f"data.root={paths['prepared_m']}", "--out", str(paths["run"]),
                 "--max-steps", "2", *TINY_OVERRIDES, "train.batch_size=2", "data.augment.rotate_degrees=0"]) == 0
    paths["checkpoint"] = paths["run"] / "checkpoints" / "last.pt"
    return paths


def test_prepared_scenes_are_the_procedural_rooms_in_metres_z_up(loop):
    rooms = ProceduralIndoor("train", SCENES)
    for name in ("m", "mm"):
        scenes = CustomDataset(loop[f"prepared_{name}"])
        assert scenes.classes == SCAN2CAD_CLASSES and len(scenes) == SCENES
        for i in range(SCENES):
            room, scene = rooms[i], scenes[i]
            np.testing.assert_allclose(scene["points"].numpy(), room["points"].numpy(), atol=2e-4)
            np.testing.assert_allclose(scene["gt", "boxes"].numpy(), room["gt", "boxes"].numpy(), atol=2e-5)
            assert torch.equal(scene["gt", "labels"], room["gt", "labels"])
            # every procedural object point is inside its own box, so the instances are the same
            assert torch.equal(scene["instance"] >= 0, room["instance"] >= 0)
    info = json.loads((loop["prepared_mm"] / "dataset.json").read_text())
    assert (info["up_axis"], info["units"]) == ("y", "mm")
    assert (loop["prepared_m"] / "val.txt").read_text().split() == ["room_002"]


def test_the_checkpoint_carries_the_dataset_description(loop):
    state = torch.load(loop["checkpoint"], weights_only=True)
    custom = state["config"]["data"]["custom"]
    assert custom["classes"] == list(SCAN2CAD_CLASSES) and state["config"]["model"]["num_classes"] == 10
    info = json.loads((loop["prepared_m"] / "dataset.json").read_text())
    np.testing.assert_allclose(custom["mean_sizes"], info["mean_sizes"])
    # so predicting needs no data folder
    moved = loop["prepared_m"].with_name("elsewhere")
    loop["prepared_m"].rename(moved)
    try:
        config, _ = load_predictor(loop["checkpoint"])
    finally:
        moved.rename(loop["prepared_m"])
    assert config.data.custom.classes == SCAN2CAD_CLASSES


@pytest.fixture(scope="module")
def predictions(loop):
    """Predict on both point folders: the metre files as trained, the y-up millimetre files by
    overriding the stored up axis and units."""
    out = {}
    for name, extra in (("m", []), ("mm", ["data.custom.up_axis=y", "data.custom.units=mm"])):
        folder = loop[name].parent / f"predicted_{name}"
        assert main(["predict", str(loop[name] / "points"), "--checkpoint", str(loop["checkpoint"]),
                     "--labels", str(folder / "labels"), "--out", str(folder / "json"), "--ply", str(folder / "ply"),
                     "--score-threshold", "0", *extra]) == 0
        out[name] = folder
    return out


def test_predictions_are_the_detections_in_each_files_own_frame(loop, predictions):
    config, detector = load_predictor(loop["checkpoint"])
    for i, scene in enumerate(f"room_{i:03d}" for i in range(SCENES)):
        cloud = next((loop["m"] / "points").glob(f"{scene}.*"))
        points, features = read_point_cloud(cloud, num_features=1)
        expected = predict(detector, config, points, features, 0.0)
        assert len(expected["boxes"]) > 0
        doc = json.loads((predictions["m"] / "json" / f"{scene}.json").read_text())
        assert doc["frame"] == "input file (z up, m)"
        np.testing.assert_allclose([b["center"] + b["size"] + [b["yaw"]] for b in doc["boxes"]],
                                   expected["boxes"].numpy(), atol=1e-5)
        assert [b["score"] for b in doc["boxes"]] == pytest.approx(expected["scores"].tolist(), abs=1e-6)
        for name in ("m", "mm"):
            labels = read_labels(predictions[name] / "labels" / f"{scene}.txt", SCAN2CAD_CLASSES, need_scores=True)
            up, units = ("z", "m") if name == "m" else ("y", "mm")
            np.testing.assert_allclose(boxes_to_scene(labels.boxes, up, units), expected["boxes"].numpy(), atol=2e-4)
            np.testing.assert_allclose(labels.scores, expected["scores"].numpy(), atol=2e-4)
            assert labels.labels.tolist() == expected["labels"].tolist()
        # the wireframes of the y-up file are in its frame: their corners span the mm boxes
        ply = (predictions["mm"] / "ply" / f"{scene}.ply").read_text().split("end_header\n")[1].splitlines()
        corners = np.array([[float(v) for v in line.split()[:3]] for line in ply[: 8 * len(expected["boxes"])]])
        np.testing.assert_allclose(points_to_scene(corners, "y", "mm").reshape(-1, 8, 3).mean(1),
                                   expected["boxes"][:, :3].numpy(), atol=1e-3)


def test_eval_of_a_predictions_folder_is_the_evaluators_on_the_same_detections(loop, predictions, tmp_path, capsys):
    config, detector = load_predictor(loop["checkpoint"])
    evaluator = IndoorEvaluator(SCAN2CAD_CLASSES, (0.1, 0.25))
    scenes = CustomDataset(loop["prepared_m"])
    for i, scene in enumerate(scenes.scenes):
        points, features = read_point_cloud(next((loop["m"] / "points").glob(f"{scene}.*")), num_features=1)
        evaluator.update([predict(detector, config, points, features, 0.0)],
                         [{"boxes": scenes[i]["gt", "boxes"], "labels": scenes[i]["gt", "labels"]}])
    expected = evaluator.compute()
    assert expected["mAP@0.1"] > 0, "the comparison needs some true positives"
    for name, up in (("m", "z"), ("mm", "y")):
        out = tmp_path / f"{name}.json"
        assert main(["eval", "--predictions", str(predictions[name] / "labels"), "--labels", str(loop[name] / "labels"),
                     "--up-axis", up, "--iou", "0.1", "0.25", "--out", str(out)]) == 0
        got = json.loads(out.read_text())
        for key in ("mAP@0.1", "mAP@0.25", "AR@0.1"):
            assert got[key] == pytest.approx(expected[key], abs=1e-6), (name, key)
        assert got["AP@0.1"] == pytest.approx(expected["AP@0.1"], abs=1e-6)
    assert f"({SCENES} scenes)" in capsys.readouterr().out

    # the labels themselves, as predictions of score 1, are perfect; lifted by half their height, a
    # third of each box overlaps (IoU 1/3): a hit at 0.25, a miss at 0.5; in the y-up mm files too
    for lift, expected_map in ((0.0, (1.0, 1.0)), (0.5, (1.0, 0.0))):
        folder = tmp_path / f"lifted_{lift}"
        for label_file in (loop["mm"] / "labels").glob("*.txt"):
            gt = read_labels(label_file, SCAN2CAD_CLASSES)
            gt.boxes[:, 1] += lift * gt.boxes[:, 5]  # y is up: move along y by DZ * lift
            write_labels(folder / label_file.name, gt.boxes, gt.labels, SCAN2CAD_CLASSES, scores=np.ones(len(gt.boxes)))
        assert main(["eval", "--predictions", str(folder), "--labels", str(loop["mm"] / "labels"), "--up-axis", "y",
                     "--out", str(folder / "m.json")]) == 0
        got = json.loads((folder / "m.json").read_text())
        assert (got["mAP@0.25"], got["mAP@0.5"]) == pytest.approx(expected_map), lift


def test_model_eval_and_bad_inputs_on_the_loop(loop, predictions, capsys):
    assert main(["eval", "custom_votenet", f"data.root={loop['prepared_m']}", *TINY_OVERRIDES,
                 "--checkpoint", str(loop["checkpoint"])]) == 0
    assert "custom_votenet on custom/val (1 scenes)" in capsys.readouterr().out
    # millimetre files given to a metre model: predicted all the same, with a warning
    cloud = loop["mm"] / "points" / "room_000.ply"
    assert main(["predict", str(cloud), "--checkpoint", str(loop["checkpoint"]), "--out", str(loop["run"] / "x.json")]) == 0
    warning = capsys.readouterr().err
    assert f"warning: {cloud}: the cloud spans" in warning and "(read as m, z up)" in warning
    # a folder with --labels only: one file per scene, one summary line on stdout, a progress bar on stderr
    folder = loop["run"] / "labels_only"
    assert main(["predict", str(loop["m"] / "points"), "--checkpoint", str(loop["checkpoint"]), "--labels", str(folder)]) == 0
    captured = capsys.readouterr()
    assert captured.out == f"predicted {SCENES} scenes (0 failed); wrote --labels {folder}\n"
    assert f"] {SCENES}/{SCENES} room_002.bin\n" in captured.err
    assert sorted(p.name for p in folder.iterdir()) == [f"room_{i:03d}.txt" for i in range(SCENES)]

    def one_line(argv) -> str:
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"eon {argv[0]}: error: "), err
        return err[0]

    # predicting into the folder again replaces its own files; a hand-edited one is refused, naming it
    assert main(["predict", str(loop["m"] / "points"), "--checkpoint", str(loop["checkpoint"]), "--labels", str(folder)]) == 0
    capsys.readouterr()
    edited = folder / "room_001.txt"
    edited.write_text(edited.read_text() + "chair 0.5 0.5 0.4 0.5 0.5 0.8 0.0 1\n")
    kept = {p.name: p.read_text() for p in folder.iterdir()}
    line = one_line(["predict", str(loop["m"] / "points"), "--checkpoint", str(loop["checkpoint"]), "--labels", str(folder)])
    assert f"{edited} was edited since eon predict wrote it" in line and "refusing to overwrite the edits" in line
    assert {p.name: p.read_text() for p in folder.iterdir()} == kept

    labels = loop["m"] / "labels"
    before = {p.name: p.read_text() for p in labels.iterdir()}
    line = one_line(["predict", str(loop["m"] / "points"), "--checkpoint", str(loop["checkpoint"]), "--labels", str(labels)])
    assert "room_000.txt exists and was not written by eon predict (labels?): refusing to overwrite it" in line
    assert {p.name: p.read_text() for p in labels.iterdir()} == before
    line = one_line(["predict", str(loop["m"] / "points"), "--checkpoint", str(loop["checkpoint"])])
    assert "predicting on a folder writes one file per scene; give --labels DIR" in line
    assert "--predictions DIR and --labels DIR go together" in one_line(["eval", "--predictions", str(labels)])
    assert "give a config and --checkpoint" in one_line(["eval", "custom_votenet"])
    line = one_line(["train", "custom_votenet", "data.root=" + str(loop["prepared_m"]), "data.custom.units=mm",
                     "--out", str(loop["run"].with_name("other"))])
    assert "data.custom.units='mm' but" in line and "was prepared with 'm'" in line
    line = one_line(["train", "custom_votenet", "data.root=" + str(loop["m"]), "--out", str(loop["run"].with_name("x"))])
    assert f"{loop['m']}: no dataset.json: not a folder written by `eon prepare custom`, or its prepare did not finish" in line
