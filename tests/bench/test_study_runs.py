"""bench/study_runs.py: the training time a study reports counts every step once, resumed or not."""

import json

from bench.study_runs import logged_training_seconds, with_logged_time


def _write_log(path, records):
    path.write_text("".join(json.dumps(r) + "\n" for r in records))


def test_the_time_comes_from_the_logged_throughput(tmp_path):
    log = tmp_path / "metrics.jsonl"
    # 10 steps at 8 scenes/s (1 s a step), 10 steps at 4 scenes/s (2 s a step), batch 8
    _write_log(log, [{"step": 10, "scenes_per_s": 8.0}, {"step": 20, "scenes_per_s": 4.0}])
    assert logged_training_seconds(log, 8) == 10 * 1.0 + 10 * 2.0


def test_steps_re_run_after_a_resume_count_once(tmp_path):
    log = tmp_path / "metrics.jsonl"
    # killed after step 20, resumed from the step-10 checkpoint: steps 11-20 ran twice, the log says so
    _write_log(log, [{"step": 10, "scenes_per_s": 8.0}, {"step": 20, "scenes_per_s": 8.0},
                     {"step": 20, "scenes_per_s": 4.0}, {"step": 30, "scenes_per_s": 4.0}])
    with open(log, "a") as f:
        f.write('{"step": 40, "scenes_')  # a line cut by the kill
    assert logged_training_seconds(log, 8) == 10 * 1.0 + 10 * 2.0 + 10 * 2.0


def test_a_run_without_a_log_keeps_its_wall_clock_time(tmp_path):
    results = {"_meta": {"train_seconds": 12.5, "batch_size": 8}}
    assert logged_training_seconds(tmp_path / "metrics.jsonl", 8) is None
    assert with_logged_time(results, tmp_path)["_meta"]["train_seconds"] == 12.5
    _write_log(tmp_path / "metrics.jsonl", [{"step": 5, "scenes_per_s": 8.0}])
    assert with_logged_time(results, tmp_path)["_meta"]["train_seconds"] == 5.0


def test_a_finished_run_of_another_length_is_refused(tmp_path, monkeypatch):
    import pytest

    import bench.study_runs as study_runs

    # a folder named as a 66-epoch run (the config's own) that holds a 24-epoch run, as older
    # studies named every run; REPORT_ONLY keeps a wrong lookup from training anything
    monkeypatch.setattr(study_runs, "REPORT_ONLY", True)
    run_dir = tmp_path / "procedural_votenet_s0"
    run_dir.mkdir()
    (run_dir / "study_eval.json").write_text(json.dumps({"val": {}, "_meta": {"epochs": 24, "steps": 720}}))
    with pytest.raises(ValueError, match="holds a 24-epoch run, this study asks for 66 epochs: rename the "
                                         "folder to procedural_votenet_e24_s0"):
        study_runs.run("procedural_votenet", 0, 66, tmp_path)
    run_dir.rename(tmp_path / "procedural_votenet_e24_s0")
    assert study_runs.run("procedural_votenet", 0, 24, tmp_path)["_meta"]["steps"] == 720
    with pytest.raises(study_runs.NotRun):  # nothing at 66 epochs now, and nothing is trained
        study_runs.run("procedural_votenet", 0, 66, tmp_path)


def test_runs_at_another_budget_get_their_own_folder():
    from bench.study_runs import run_name

    assert run_name("procedural_votenet", 2, 66) == "procedural_votenet_s2"  # the config's own epochs
    assert run_name("procedural_votenet", 2, 24) == "procedural_votenet_e24_s2"


def _finished_run(run_dir, steps, val):
    """A run folder as the study leaves it: checkpoint, in-training evaluations, result file."""
    (run_dir / "checkpoints").mkdir(parents=True)
    (run_dir / "checkpoints" / "last.pt").write_bytes(b"weights at the budget")
    _write_log(run_dir / "eval.jsonl", [{"step": s, "epoch": s // 30 - 1, "results": {
        split: {"mAP@0.25": v, "mAP@0.5": v / 2} for split in ("val", "unusual")}} for s, v in zip(steps, val)])
    (run_dir / "study_eval.json").write_text(json.dumps({"val": {"mAP@0.25": val[-1]}, "_meta": {"epochs": 66}}))


def test_a_continuation_starts_from_the_run_at_its_last_lr_and_leaves_the_run_alone(tmp_path, monkeypatch):
    import bench.study_runs as study_runs

    base = tmp_path / "procedural_votenet_s0"
    _finished_run(base, [990, 1980], [0.5, 0.7])
    seen = {}

    def fake_train(config, run_dir, resume):
        seen["train"] = config.train
        seen["every"] = config.eval.every_epochs
        seen["start"] = (run_dir / "checkpoints" / "last.pt").read_bytes()
        seen["history"] = (run_dir / "eval.jsonl").read_text()
        (run_dir / "checkpoints" / "last.pt").write_bytes(b"weights after 88 epochs")
        return {"checkpoint": str(run_dir / "checkpoints" / "last.pt"), "step": 2640}

    monkeypatch.setattr(study_runs, "train", fake_train)
    monkeypatch.setattr(study_runs, "load_detector", lambda config, checkpoint: checkpoint)
    monkeypatch.setattr(study_runs, "evaluate_splits", lambda detector, config: {"val": {"mAP@0.25": 0.74}})
    result = study_runs.extend("procedural_votenet", 0, 66, 88, tmp_path, ["eval.every_epochs=11"])
    assert result["val"]["mAP@0.25"] == 0.74 and result["_meta"]["epochs"] == 88
    assert seen["start"] == b"weights at the budget"
    assert seen["history"] == (base / "eval.jsonl").read_text()  # the continuation's curve starts with the run's
    assert (seen["train"].epochs, seen["train"].lr_decay_epochs, seen["train"].seed, seen["every"]) == (88, (55,), 0, 11)
    assert (base / "checkpoints" / "last.pt").read_bytes() == b"weights at the budget"
    assert (tmp_path / "procedural_votenet_s0_to88" / "study_eval.json").is_file()


def test_a_continuation_must_go_past_the_budget_and_is_not_trained_in_report_only(tmp_path, monkeypatch):
    import pytest

    import bench.study_runs as study_runs

    with pytest.raises(ValueError, match="must go past the run's 66 epochs, got 66"):
        study_runs.extend("procedural_votenet", 0, 66, 66, tmp_path)
    monkeypatch.setattr(study_runs, "REPORT_ONLY", True)
    with pytest.raises(study_runs.NotRun, match="continued to 88 epochs"):
        study_runs.extend("procedural_votenet", 0, 66, 88, tmp_path)


def test_the_continuation_table_starts_at_the_budget_and_names_the_seeds_not_run(tmp_path, monkeypatch):
    import argparse

    import bench.study as study
    import bench.study_runs as study_runs

    monkeypatch.setattr(study_runs, "REPORT_ONLY", True)
    for seed, (at_budget, after) in enumerate([(0.70, [0.71, 0.74]), (0.72, [0.70, 0.72])]):
        _finished_run(tmp_path / f"procedural_votenet_s{seed}", [990, 1980], [0.5, at_budget])
        _finished_run(tmp_path / f"procedural_votenet_s{seed}_to88", [990, 1980, 2310, 2640], [0.5, at_budget, *after])
    text = study.continuation(argparse.Namespace(seeds=[0, 1, 2], epochs=66, extend_epochs=88), tmp_path)
    assert "Seeds [0, 1]; not run yet for seeds [2]." in text
    rows = [line for line in text.splitlines() if line.startswith("| ") and not line.startswith("| step")]
    assert [row.split(" | ")[0] for row in rows] == ["| 1980 (budget)", "| 2310", "| 2640"]
    assert rows[-1].split(" | ")[1] == "73.0 ± 1.4"  # val mAP@0.25 at 2640, mean ± std of 74 and 72
    assert text.rstrip().endswith("from step 1980 to 2640 (mean over the seeds continued): val +2.0, unusual +2.0.")


def test_the_run_of_a_killed_study_is_taken_over_and_a_live_one_waited_for(tmp_path, monkeypatch):
    import subprocess
    import sys

    import bench.study_runs as study_runs

    trained = []

    def fake_train(config, run_dir, resume):
        trained.append(run_dir.name)
        return {"checkpoint": str(run_dir / "last.pt"), "step": 30}

    monkeypatch.setattr(study_runs, "train", fake_train)
    monkeypatch.setattr(study_runs, "load_detector", lambda config, checkpoint: None)
    monkeypatch.setattr(study_runs, "evaluate_splits", lambda detector, config: {"val": {"mAP@0.25": 0.5}})
    killed = subprocess.Popen([sys.executable, "-c", "pass"])
    killed.wait()
    run_dir = tmp_path / "procedural_votenet_e1_s0"
    run_dir.mkdir()
    (run_dir / ".study.lock").write_text(str(killed.pid))  # left by a study that is gone
    assert study_runs.run("procedural_votenet", 0, 1, tmp_path)["val"]["mAP@0.25"] == 0.5
    assert trained == ["procedural_votenet_e1_s0"]

    alive = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        other = tmp_path / "procedural_votenet_e1_s1"
        other.mkdir()
        (other / ".study.lock").write_text(str(alive.pid))
        monkeypatch.setattr(study_runs.time, "sleep", lambda s: (other / "study_eval.json").write_text(
            '{"val": {"mAP@0.25": 0.25}, "_meta": {"epochs": 1}}'))  # the other process finishes meanwhile
        assert study_runs.run("procedural_votenet", 1, 1, tmp_path)["val"]["mAP@0.25"] == 0.25
        assert trained == ["procedural_votenet_e1_s0"]  # waited for, not trained again
    finally:
        alive.kill()
        alive.wait()
