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
