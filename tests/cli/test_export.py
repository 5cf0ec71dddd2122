"""`eon export`: a 1-step tiny checkpoint exported, run by the torch-only runner on a .ply in a
process that cannot import eon, and compared with `eon predict`; the exported program's C_4
equivariance; the refusals."""

import ast
import math
import os
import subprocess
import sys
import sysconfig
from pathlib import Path

import numpy as np
import pytest
import torch

from detectors.tiny import TINY_OVERRIDES
from eon.cli import main
from eon.data.io.pointcloud import _import_open3d, read_point_cloud
from eon.data.synthetic.indoor import ProceduralIndoor
from eon.experiment import class_names, load_experiment
from eon.export import export_file, program_equivariance
from eon.export_runner import detect, load_program, read_cloud
from eon.export_runner import main as runner_main
from eon.geometry.group import rotate_boxes_by_element, rotate_points_by_element, wrap_angle
from eon.geometry.nms import batched_nms_3d, nms_keep_mask
from eon.pipeline import train

CONFIG = "configs/procedural_eon_votenet.yaml"
RUNNER = Path(__file__).resolve().parents[2] / "eon" / "export_runner.py"
# what a machine with only torch and numpy has not: the runner must not need any of them
ABSENT = ("eon", "tensordict", "numba", "scipy", "open3d", "yaml", "rerun", "zenoh")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """{"checkpoint", "program", "ply", "root"}: one trained step of tiny EON-VoteNet, exported by
    `eon export`, and a procedural room saved as a binary .ply (double x y z, uchar colours)."""
    root = tmp_path_factory.mktemp("export")
    train(load_experiment(CONFIG, TINY_OVERRIDES), root / "run", max_steps=1)
    checkpoint = root / "run" / "checkpoints" / "last.pt"
    assert main(["export", CONFIG, *TINY_OVERRIDES, "--checkpoint", str(checkpoint),
                 "--out", str(root / "model.pt2")]) == 0
    points = ProceduralIndoor("val", 1)[0]["points"].numpy()
    o3d = _import_open3d()
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    cloud.colors = o3d.utility.Vector3dVector(np.full((len(points), 3), 0.5))
    o3d.io.write_point_cloud(str(root / "room.ply"), cloud)
    return {"checkpoint": checkpoint, "program": root / "model.pt2", "ply": root / "room.ply", "root": root}


def _torch_only(args, cwd) -> subprocess.CompletedProcess:
    """Run ``python -S`` with only the venv's site-packages on the path (no .pth files, so no
    editable eon) and every module of `ABSENT` blocked: what a machine with torch alone runs."""
    blocked = "; ".join(f"sys.modules[{m!r}] = None" for m in ABSENT)
    code = f"import runpy, sys; {blocked}; sys.argv = {args!r}; runpy.run_path(sys.argv[0], run_name='__main__')"
    env = {"PATH": os.environ.get("PATH", ""), "PYTHONPATH": sysconfig.get_paths()["purelib"], "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-S", "-c", code], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=300)


def _label_rows(path: Path) -> list[tuple[str, list[float]]]:
    """(class, [cx cy cz dx dy dz yaw score]) of each line of a predictions label file."""
    lines = [line.split() for line in path.read_text().splitlines() if not line.startswith("#")]
    return [(words[0], [float(v) for v in words[1:]]) for words in lines]


def test_the_runner_with_torch_alone_writes_predicts_boxes(exported, tmp_path):
    # the runner's process cannot import eon (nor tensordict, numba, scipy)
    probe = subprocess.run([sys.executable, "-S", "-c", "import eon"], cwd=tmp_path, capture_output=True, text=True,
                           env={"PYTHONPATH": sysconfig.get_paths()["purelib"]})
    assert probe.returncode != 0 and "No module named 'eon'" in probe.stderr
    runner = tmp_path / "export_runner.py"  # copied beside the program, as on a machine without EON
    runner.write_text(RUNNER.read_text())
    ran = _torch_only([str(runner), str(exported["program"]), str(exported["ply"]), "--labels", str(tmp_path / "runner"),
                       "--score-threshold", "0"], tmp_path)
    assert ran.returncode == 0, ran.stderr
    assert main(["predict", str(exported["ply"]), "--checkpoint", str(exported["checkpoint"]), "--labels",
                 str(tmp_path / "predict"), "--score-threshold", "0"]) == 0
    ours, theirs = (_label_rows(tmp_path / folder / "room.txt") for folder in ("runner", "predict"))
    assert len(ours) == len(theirs) > 0
    assert [name for name, _ in ours] == [name for name, _ in theirs]
    np.testing.assert_allclose([v for _, v in ours], [v for _, v in theirs], rtol=0, atol=2e-6)
    header = (tmp_path / "runner" / "room.txt").read_text().splitlines()[0]
    assert header.startswith("# eon predict: CLASS CX CY CZ DX DY DZ YAW SCORE; frame: scene (z up)")
    assert f"program {exported['program']}" in header


def test_the_runner_prints_the_lines_and_refuses_to_overwrite_labels(exported, tmp_path, capsys):
    _, meta = load_program(exported["program"])
    assert meta["num_points"] == 2048 and meta["feature_kind"] == "none" and meta["seed"] == 0
    assert meta["classes"] == list(class_names(load_experiment(CONFIG, TINY_OVERRIDES).data))
    args = [str(exported["program"]), str(exported["ply"]), "--score-threshold", "0.05"]
    assert runner_main(args) == 0
    printed = capsys.readouterr().out
    assert runner_main([*args, "--labels", str(tmp_path)]) == 0
    assert (tmp_path / "room.txt").read_text() == printed and printed.count("\n") > 1
    (tmp_path / "room.txt").write_text("chair 0 0 0 1 1 1 0\n")  # labels, not predictions
    assert runner_main([*args, "--labels", str(tmp_path)]) == 2
    assert "was not written by eon predict" in capsys.readouterr().err
    assert (tmp_path / "room.txt").read_text() == "chair 0 0 0 1 1 1 0\n"


def test_the_runners_ply_reader_reads_what_eons_reads(exported, tmp_path):
    points = np.random.default_rng(0).uniform(-3, 3, (50, 3)).astype(np.float32)
    colours = np.random.default_rng(1).integers(0, 256, (50, 3))
    rows = "".join(f"{x!r} {y!r} {z!r} {r} {g} {b}\n" for (x, y, z), (r, g, b) in zip(points.tolist(), colours.tolist()))
    ascii_ply = tmp_path / "ascii.ply"
    ascii_ply.write_text("ply\nformat ascii 1.0\ncomment made by hand\nelement vertex 50\nproperty float x\n"
                         "property float y\nproperty float z\nproperty uchar red\nproperty uchar green\n"
                         f"property uchar blue\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n{rows}")
    for path in (exported["ply"], ascii_ply):
        ours, theirs = read_cloud(path), read_point_cloud(path)
        assert np.array_equal(ours[0], theirs[0]) and np.array_equal(ours[1], theirs[1]), path


def test_the_exported_program_keeps_exact_c4_equivariance(exported):
    program, meta = load_program(exported["program"])
    points, features = read_cloud(exported["ply"])
    report = program_equivariance(program, meta, points, features, 4)
    assert report.passed and report.seed_index_mismatch == 0.0, report.format()
    # and its detections: the rotated room's are the room's, rotated (same scores, same labels)
    base = detect(program, meta, points, features, score_threshold=0.05)
    for k in (1, 2, 3):
        turned = detect(program, meta, rotate_points_by_element(torch.from_numpy(points), k, 4), features, 0.05)
        expected = rotate_boxes_by_element(base["boxes"], k, 4)
        assert torch.equal(turned["labels"], base["labels"]) and len(base["labels"]) > 0
        torch.testing.assert_close(turned["scores"], base["scores"], rtol=0, atol=1e-5)
        torch.testing.assert_close(turned["boxes"][:, :6], expected[:, :6], rtol=0, atol=1e-4)
        assert wrap_angle(turned["boxes"][:, 6] - expected[:, 6]).abs().max() < 1e-4


def test_plain_votenet_exports_and_fails_the_equivariance_check(tmp_path):
    config = "configs/procedural_votenet.yaml"
    train(load_experiment(config, TINY_OVERRIDES), tmp_path / "run", max_steps=1)
    check = export_file(config, tmp_path / "run" / "checkpoints" / "last.pt", tmp_path / "votenet.pt2", TINY_OVERRIDES)
    assert check.matches and check.detections > 0, check.format()
    assert not check.equivariance.passed  # the check can fail: VoteNet's boxes do not turn with the room
    assert (tmp_path / "votenet.pt2").is_file()


def test_pointrcnn_is_refused_with_one_line_naming_the_op(tmp_path, capsys):
    checkpoint = tmp_path / "any.pt"
    checkpoint.write_bytes(b"")  # refused before the weights are read
    assert main(["export", "street_eon_pointrcnn", "--checkpoint", str(checkpoint), "--out",
                 str(tmp_path / "p.pt2")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("eon export: error: cannot export: eon_pointrcnn: PointRCNN's RoI "
                                                   "selection (greedy BEV NMS"), err
    assert not (tmp_path / "p.pt2").exists()


def test_fixed_shape_nms_keeps_what_the_greedy_pass_keeps():
    generator = torch.Generator().manual_seed(0)
    centres = torch.rand(64, 3, generator=generator) * 3
    sizes = 0.3 + torch.rand(64, 3, generator=generator)
    boxes = torch.cat([centres, sizes, (torch.rand(64, 1, generator=generator) - 0.5) * 2 * math.pi], dim=1)
    scores = torch.rand(64, generator=generator).round(decimals=1)  # ties keep the lower index first
    labels = torch.randint(3, (64,), generator=generator)

    class Keep(torch.nn.Module):
        def forward(self, boxes, scores, labels):
            return nms_keep_mask(boxes, scores, labels, 0.1)

    traced = torch.export.export(Keep(), (boxes, scores, labels), strict=False).module()
    expected = torch.zeros(64, dtype=torch.bool)
    expected[batched_nms_3d(boxes, scores, labels, 0.1)] = True
    assert 0 < int(expected.sum()) < 64
    assert torch.equal(traced(boxes, scores, labels), expected)
    assert torch.equal(nms_keep_mask(boxes, scores, labels, 0.1), expected)


def test_the_runner_imports_only_torch_numpy_and_the_standard_library():
    tree = ast.parse(RUNNER.read_text())
    names = {alias.name.split(".")[0] for node in ast.walk(tree) if isinstance(node, ast.Import) for alias in node.names}
    names |= {node.module.split(".")[0] for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and node.module}
    assert names - set(sys.stdlib_module_names) == {"torch", "numpy"}


def test_eon_group_free_exports_with_exact_equivariance(tmp_path):
    config = "configs/procedural_eon_group_free.yaml"
    overrides = [o for o in TINY_OVERRIDES if ".kpconv." not in o and "aggregation" not in o and "num_proposals" not in o]
    overrides += ["model.num_queries=16", "model.num_layers=1", "model.num_heads=2", "model.ffn_channels=32"]
    train(load_experiment(config, overrides), tmp_path / "run", max_steps=1)
    check = export_file(config, tmp_path / "run" / "checkpoints" / "last.pt", tmp_path / "gf.pt2", overrides)
    assert check.matches and check.detections > 0, check.format()
    assert check.equivariance.passed and check.equivariance.seed_index_mismatch == 0.0, check.format()
