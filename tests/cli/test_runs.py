"""`eon runs DIR...` (eon/runs.py): one table of training runs, and --plot their learning curves.
A real tiny training, a copy of it with other evaluations and a changed setting, a run still
training, a run without a checkpoint."""

import json
import os
import re
import shutil

import pytest
import yaml

from detectors.tiny import TINY_EVALUATED_TRAINING
from eon.cli import main
from eon.train.trainer import RUN_LOCK
from telemetry.test_monitor import read_rrd


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """{name: run directory}: "tiny" (trained: 2 epochs x 2 steps, evaluated after each epoch);
    "copy" (its checkpoint, evaluations 50% then 25% val and 10% then 30% unusual, train.lr changed);
    "live" (a copy a live process holds, writing an evaluation); "new" (a config and nothing else yet)."""
    root = tmp_path_factory.mktemp("runs")
    assert main(["train", "procedural_votenet", *TINY_EVALUATED_TRAINING, "--out", str(root / "tiny")]) == 0
    copy = root / "copy"
    shutil.copytree(root / "tiny", copy)
    config = yaml.safe_load((copy / "config.yaml").read_text())
    config["train"]["lr"] = 0.01
    (copy / "config.yaml").write_text(yaml.safe_dump(config))
    (copy / "eval.jsonl").write_text("".join(json.dumps(record) + "\n" for record in [
        {"step": 2, "epoch": 0, "results": {"val": {"mAP@0.25": 0.5}, "unusual": {"mAP@0.25": 0.1}}},
        {"step": 4, "epoch": 1, "results": {"val": {"mAP@0.25": 0.25}, "unusual": {"mAP@0.25": 0.3}}}]))
    shutil.copytree(root / "tiny", root / "live")
    (root / "live" / RUN_LOCK).write_text(str(os.getpid()))
    with open(root / "live" / "eval.jsonl", "a") as f:
        f.write('{"step": 6, "epoch": 2, "resu')  # a line being written
    (root / "new").mkdir()
    shutil.copyfile(root / "tiny" / "config.yaml", root / "new" / "config.yaml")
    return {name: root / name for name in ("tiny", "copy", "live", "new")}


def table(capsys, *args) -> tuple[int, dict[str, dict[str, str]], str]:
    """Run `eon runs`; (exit code, {run: {column: cell}}, the rest of the output)."""
    code = main(["runs", *map(str, args)])
    out, err = capsys.readouterr()
    lines = out.splitlines()
    if code != 0:
        return code, {}, err
    header = re.split(r"\s{2,}", lines[0])
    rows = {}
    for line in lines[2:]:
        cells = re.split(r"\s{2,}", line)
        if len(cells) < len(header) - 1:
            break
        rows[cells[0]] = dict(zip(header, cells))
    return code, rows, "\n".join(lines[2 + len(rows):])


def test_the_table_has_each_runs_status_steps_time_scores_and_changed_settings(runs, capsys):
    code, rows, notes = table(capsys, *runs.values())
    assert code == 0 and list(rows) == [str(path) for path in runs.values()]
    tiny, copy = rows[str(runs["tiny"])], rows[str(runs["copy"])]
    assert (tiny["config"], tiny["status"], tiny["steps"], tiny["epochs"]) == ("procedural_votenet", "finished", "4", "2/2")
    assert re.fullmatch(r"\d+s|\d+m\d\ds", tiny["time"])
    evals = [json.loads(line) for line in (runs["tiny"] / "eval.jsonl").read_text().splitlines()]
    val = [100 * record["results"]["val"]["mAP@0.25"] for record in evals]
    assert tiny["val final"] == f"{val[-1]:.1f}" and tiny["val best"].startswith(f"{max(val):.1f} @")
    assert (copy["val final"], copy["val best"], copy["unusual final"], copy["unusual best"]) == (
        "25.0", "50.0 @2", "30.0", "30.0 @4")
    # the settings given on the command line, found by comparing with the shipped config
    changed = tiny["changed settings"].split()
    assert "data.num_points=2048" in changed and "model.aggregation_channels=[16,16]" in changed
    assert "train.epochs=2" in changed and not any(s.startswith("train.lr=") for s in changed)
    assert "train.lr=0.01" in copy["changed settings"].split()
    live = rows[str(runs["live"])]
    assert live["status"] == "training" and live["val final"] == tiny["val final"]  # the cut line is left out
    new = rows[str(runs["new"])]
    assert (new["status"], new["steps"], new["val final"]) == ("no checkpoint", "-", "-")
    assert notes.splitlines()[0].startswith("mAP in percent (mAP@0.25)")


def test_a_folder_of_runs_stands_for_them_and_other_paths_are_named(runs, capsys, tmp_path):
    (tmp_path / "notes.txt").write_text("")
    code, rows, notes = table(capsys, runs["tiny"].parent, tmp_path / "notes.txt")
    assert code == 0 and list(rows) == [str(runs[name]) for name in ("copy", "live", "new", "tiny")]
    assert notes.splitlines()[-1] == f"left out (not run directories): {tmp_path / 'notes.txt'}"
    code, _, err = table(capsys, tmp_path / "notes.txt", tmp_path / "missing")
    assert code == 2 and err.count("\n") == 1 and "no run directory (a folder with config.yaml)" in err


def test_plot_draws_every_evaluated_run_on_one_recording(runs, capsys, tmp_path):
    code, _, notes = table(capsys, runs["tiny"], runs["copy"], runs["new"], "--plot", tmp_path / "curves.rrd")
    assert code == 0 and notes.splitlines()[-1] == f"wrote {tmp_path / 'curves.rrd'}"
    rows = read_rrd(tmp_path / "curves.rrd")
    curve = [(r["step"], r["Scalars:scalars"][0]) for r in rows["/curves/val/copy"] if "step" in r]
    assert curve == [(2, 50.0), (4, 25.0)]
    assert [r["step"] for r in rows["/curves/unusual/tiny"] if "step" in r] == [2, 4]
    assert not any("new" in entity for entity in rows)  # nothing evaluated: no curve


def test_plot_refuses_other_files_and_a_picture_it_cannot_draw(runs, capsys, tmp_path):
    from dashboards.screenshot import missing_renderer

    code, _, err = table(capsys, runs["tiny"], "--plot", tmp_path / "curves.txt")
    assert code == 2 and "give a file name ending in .rrd (a rerun recording) or .png (a picture)" in err
    if missing_renderer() is None:
        pytest.skip("the rerun viewer can render here (the picture is bench/learning_curve.py's)")
    code, _, err = table(capsys, runs["tiny"], "--plot", tmp_path / "curves.png")
    assert code == 2 and f"(--plot {tmp_path / 'curves.rrd'})" in err and not (tmp_path / "curves.rrd").exists()


@pytest.mark.slow  # the rerun viewer renders under Xvfb (~30 s on 2 cores)
def test_plot_png_is_the_viewers_picture_of_the_curves(runs, capsys, tmp_path):
    from dashboards.screenshot import colourful_fraction, missing_renderer

    reason = missing_renderer()
    if reason:
        pytest.skip(f"the rerun viewer cannot render here: {reason}")
    code, _, notes = table(capsys, runs["tiny"], runs["copy"], "--plot", tmp_path / "curves.png")
    assert code == 0 and notes.splitlines()[-1] == f"wrote {tmp_path / 'curves.png'}"
    assert (tmp_path / "curves.rrd").is_file()  # the recording the picture is of
    assert colourful_fraction(tmp_path / "curves.png", (0.0, 0.1, 1.0, 0.8)) > 0.002  # the curves' colours
