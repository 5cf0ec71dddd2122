"""`eon predict`: a 1-step tiny checkpoint run on a procedural scene saved as .ply/.bin/.npy."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from rerun.chunk import RrdReader

from detectors.tiny import TINY_OVERRIDES
from eon.cli import main
from eon.data.classes import SCAN2CAD_CLASSES
from eon.data.io.pointcloud import _import_open3d
from eon.data.synthetic.indoor import ProceduralIndoor
from eon.experiment import experiment_from_dict, load_experiment
from eon.pipeline import load_detector, train
from eon.predict import predict, predict_file
from eon.train.checkpoint import save_checkpoint

CONFIG = "configs/procedural_eon_votenet.yaml"


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """{"checkpoint", "ply", "bin", "npy", "points"}: one trained step and one scene in three formats."""
    root = tmp_path_factory.mktemp("predict")
    config = load_experiment(CONFIG, TINY_OVERRIDES)
    train(config, root / "run", max_steps=1)
    points = ProceduralIndoor("val", 1)[0]["points"].numpy()
    np.save(root / "scene.npy", points)
    points.tofile(root / "scene.bin")
    o3d = _import_open3d()
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    cloud.colors = o3d.utility.Vector3dVector(np.full((len(points), 3), 0.5))
    o3d.io.write_point_cloud(str(root / "scene.ply"), cloud)
    return {"checkpoint": root / "run" / "checkpoints" / "last.pt", "points": points, "root": root,
            **{ext: root / f"scene.{ext}" for ext in ("ply", "bin", "npy")}}


def _predict(files, input_path, *extra) -> dict:
    out = Path(input_path).with_suffix(".json")
    code = main(["predict", str(input_path), "--checkpoint", str(files["checkpoint"]), "--out", str(out),
                 "--score-threshold", "0", *extra])
    assert code == 0
    return json.loads(out.read_text())


def test_checkpoint_stores_the_experiment_config(files):
    state = torch.load(files["checkpoint"], weights_only=True)
    stored = experiment_from_dict(state["config"])
    assert stored == load_experiment(CONFIG, TINY_OVERRIDES)


def test_json_boxes_from_each_file_format(files):
    results = {ext: _predict(files, files[ext], *(["--features", "0"] if ext == "bin" else [])) for ext in ("npy", "bin", "ply")}
    doc = results["npy"]
    assert set(doc) == {"input", "frame", "boxes"} and doc["frame"] == "scene (z up)"
    assert doc["input"] == str(files["npy"])
    assert doc["boxes"], "an untrained model still proposes boxes above score 0.05"
    for box in doc["boxes"]:
        assert set(box) == {"center", "size", "yaw", "label", "score"}
        assert len(box["center"]) == 3 and len(box["size"]) == 3 and min(box["size"]) > 0
        assert -math.pi <= box["yaw"] < math.pi and box["label"] in SCAN2CAD_CLASSES
    scores = [b["score"] for b in doc["boxes"]]
    assert scores == sorted(scores, reverse=True)
    # the same points give the same detections whatever the container (the .ply's colours are
    # dropped by a geometry-only model); resampling is seeded, so runs repeat
    for ext in ("bin", "ply"):
        assert results[ext]["boxes"] == doc["boxes"], ext


def test_score_threshold_wireframes_and_recording(files, tmp_path):
    all_boxes = _predict(files, files["npy"])["boxes"]
    threshold = all_boxes[len(all_boxes) // 2]["score"]
    ply, rrd = tmp_path / "boxes.ply", tmp_path / "scene.rrd"
    doc = _predict(files, files["npy"], "--score-threshold", str(threshold), "--ply", str(ply), "--rrd", str(rrd))
    kept = [b for b in all_boxes if b["score"] >= threshold]
    assert doc["boxes"] == kept and 0 < len(kept) < len(all_boxes)

    header = ply.read_text().split("end_header")[0]
    assert f"element vertex {8 * len(kept)}" in header and f"element edge {12 * len(kept)}" in header

    pred = {}
    for chunk in RrdReader(rrd).store().stream():
        if chunk.entity_path == "/scene/pred":
            batch = chunk.to_record_batch()
            pred = {n: batch.column(n).to_pylist()[0] for n in batch.schema.names if n.startswith("Boxes3D:")}
    np.testing.assert_allclose(pred["Boxes3D:centers"], [b["center"] for b in kept], rtol=1e-6)
    assert pred["Boxes3D:labels"] == [f"{b['label']} {b['score']:.2f}" for b in kept]


def test_rotating_the_input_by_90_degrees_rotates_the_boxes(files, tmp_path):
    """EON-VoteNet is C4-equivariant and the resampling picks the same indices, so the whole
    predict path (file -> scene -> transform -> detector -> JSON) commutes with the rotation."""
    x, y, z = files["points"].T
    np.save(tmp_path / "rotated.npy", np.stack([-y, x, z], 1))
    boxes = _predict(files, files["npy"])["boxes"]
    rotated = _predict(files, tmp_path / "rotated.npy")["boxes"]
    assert len(rotated) == len(boxes)
    for a, b in zip(boxes, rotated):
        cx, cy, cz = a["center"]
        np.testing.assert_allclose(b["center"], [-cy, cx, cz], atol=1e-4)
        np.testing.assert_allclose(b["size"], a["size"], atol=1e-4)
        turn = (b["yaw"] - a["yaw"] - math.pi / 2 + math.pi) % (2 * math.pi) - math.pi
        assert abs(turn) < 1e-4 and b["label"] == a["label"]
        assert b["score"] == pytest.approx(a["score"], abs=1e-5)


def test_prints_json_without_out_and_small_clouds_are_repeated(files, tmp_path, capsys):
    np.save(tmp_path / "small.npy", files["points"][:300])  # fewer than data.num_points = 2048
    assert main(["predict", str(tmp_path / "small.npy"), "--checkpoint", str(files["checkpoint"])]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["input"] == str(tmp_path / "small.npy") and all(b["score"] >= 0.3 for b in doc["boxes"])


def _error(files, input_path, *extra, capsys) -> str:
    code = main(["predict", str(input_path), "--checkpoint", str(files["checkpoint"]), *extra])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and err.startswith("eon predict: error: "), err
    return err


def test_bad_inputs_exit_2_with_one_line(files, tmp_path, capsys):
    assert "nothing.npy: no such file" in _error(files, tmp_path / "nothing.npy", capsys=capsys)
    files["points"][:5, :2].tofile(tmp_path / "odd.bin")  # 40 bytes: not a multiple of 12
    assert "odd.bin: 40 bytes is not a whole number of points" in _error(files, tmp_path / "odd.bin", "--features", "0", capsys=capsys)
    # a .bin says nothing of its width: an indoor model without colour does not guess (0 ran ScanNet's 6-float .bin as junk)
    assert (f"{files['bin']}: a .bin file does not say how many float32 values follow x y z in each point; give "
            "--features F") in _error(files, files["bin"], capsys=capsys)
    bad = files["points"].copy()
    bad[10, 2] = np.nan
    np.save(tmp_path / "nan.npy", bad)
    assert "nan.npy: 1 of" in _error(files, tmp_path / "nan.npy", capsys=capsys)


def test_checkpoint_config_problems_exit_2(files, tmp_path, capsys):
    # a checkpoint of the EON model read as plain VoteNet: the weights don't fit
    other = ["--config", "configs/procedural_votenet.yaml", *TINY_OVERRIDES]
    err = _error(files, files["npy"], *other, capsys=capsys)
    assert "does not match config 'procedural_votenet'" in err and str(files["checkpoint"]) in err

    # a checkpoint without a stored config needs --config
    state = torch.load(files["checkpoint"], weights_only=True)
    del state["config"]
    old = save_checkpoint(tmp_path / "old.pt", state)
    err = _error({"checkpoint": old}, files["npy"], capsys=capsys)
    assert "old.pt: stores no experiment config" in err and "--config" in err
    doc = predict_file(old, files["npy"], out=tmp_path / "old.json", config=CONFIG, overrides=TINY_OVERRIDES,
                       score_threshold=0.0)
    assert doc["boxes"] == _predict(files, files["npy"])["boxes"]


def test_colour_model_needs_rgb_in_unit_range(files):
    config = load_experiment(CONFIG, [*TINY_OVERRIDES, "data.use_color=true", "model.input_features=4"])
    detector = load_detector(config, None)
    points = files["points"][:500]
    with pytest.raises(ValueError, match="x.ply: the model uses colour .* but the cloud has no RGB"):
        predict(detector, config, points, None, source="x.ply")
    with pytest.raises(ValueError, match=r"x.ply: RGB features must be in \[0, 1\]"):
        predict(detector, config, points, np.full((500, 3), 200.0), source="x.ply")
    extra = np.concatenate([np.full((500, 3), 0.5), np.full((500, 2), 7.0)], 1)  # RGB + 2 unused columns
    out = predict(detector, config, points, extra)
    assert out["boxes"].shape[1:] == (7,) and len(out["scores"]) == len(out["labels"]) == len(out["boxes"])
