"""Experiment tracking (train.loggers, eon/train/tracking.py): what a training sends to CSV,
TensorBoard and MLflow, read back with each tool's own reader (MLflow's client on a sqlite store,
TensorBoard's event accumulator) and compared with the run's metrics.jsonl and eval.jsonl."""

import json
import shutil
import sys
import warnings
from pathlib import Path

import pytest

from eon.config import ConfigError
from eon.train import Trainer
from eon.train.distributed import DistInfo

sys.path.insert(0, str(Path(__file__).parent))
import train_dummy as dummy  # noqa: E402

mlflow = pytest.importorskip("mlflow", reason="the tracking extra (pip install -e '.[test]')")
event_accumulator = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator")


def fake_eval(model, epoch):
    """Numbers shaped like the pipeline's evaluation summary; a class without ground truth is None."""
    value = 0.125 * (epoch + 1)
    return {"val": {"mAP@0.25": value, "AP@0.25": {"chair": value, "table": None}},
            "unusual": {"mAP@0.25": value / 2, "AP@0.25": {"chair": value / 4, "table": value}}}


def make_trainer(run_dir, **config):
    import torch

    torch.manual_seed(0)
    train = dummy.tiny_config(**config)
    return Trainer(dummy.make_model(), dummy.TinyLoss(), dummy.TinyScenes(10), dummy.collate, train, run_dir,
                   eval_fn=fake_eval, eval_every_epochs=1, resolved_config={"name": "tiny", "train": train.to_dict()})


def jsonl(path) -> list[dict]:
    return [json.loads(line) for line in Path(path).read_text().splitlines()]


@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    """A run logged to CSV, TensorBoard and MLflow, interrupted and resumed: the first session
    trains to step 6 (evaluating at steps 3 and 6), then its checkpoint is rolled back to step 3
    (a kill after step 6 whose last checkpoint was step 3), and a second session resumes from step 3 to
    the end (step 9), logging steps 4-6 again."""
    run_dir = tmp_path_factory.mktemp("tracked") / "run"
    loggers = ("csv", "tensorboard", "mlflow")
    with pytest.MonkeyPatch.context() as env:
        env.setenv("MLFLOW_DISABLE_TELEMETRY", "true")
        assert make_trainer(run_dir, loggers=loggers).fit(max_steps=6)["step"] == 6
        first_run_id = json.loads((run_dir / "tracking.json").read_text())["mlflow"]["run_id"]
        shutil.copyfile(run_dir / "checkpoints" / "epoch_0000.pt", run_dir / "checkpoints" / "last.pt")
        assert make_trainer(run_dir, loggers=loggers).fit(resume="auto")["step"] == 9
    metrics = jsonl(run_dir / "metrics.jsonl")
    assert [row["step"] for row in metrics] == list(range(1, 10))
    return run_dir, metrics, jsonl(run_dir / "eval.jsonl"), first_run_id


def test_mlflow_holds_one_run_with_its_params_curves_and_final_checkpoint(tracked):
    run_dir, metrics, evals, first_run_id = tracked
    client = mlflow.MlflowClient(f"sqlite:///{run_dir / 'mlflow.db'}")
    experiment = client.get_experiment_by_name("tiny")  # the config's name
    [run] = client.search_runs([experiment.experiment_id])  # the resumed session continued it
    assert run.info.run_id == first_run_id == json.loads((run_dir / "tracking.json").read_text())["mlflow"]["run_id"]
    assert run.info.run_name == "run" and run.info.status == "FINISHED"
    params = run.data.params
    assert params["train.lr"] == "0.001" and params["train.lr_decay_epochs"] == "[1, 2]"
    assert params["train.loggers"] == '["csv", "tensorboard", "mlflow"]' and params["name"] == "tiny"

    def history(key):  # steps 4-6 were logged by both sessions, with the same values (exact resume)
        return {(m.step, m.value) for m in client.get_metric_history(run.info.run_id, key)}

    for key in ("loss/total", "loss/box", "loss/size", "lr"):
        assert history(key) == {(row["step"], row[key]) for row in metrics}, key
    assert {step for step, _ in history("scenes_per_s")} == {step for step, _ in history("memory_mb")} == set(range(1, 10))
    assert len(client.get_metric_history(run.info.run_id, "loss/total")) == 9 + 3
    assert [(r["step"], r["epoch"]) for r in evals] == [(3, 0), (6, 1), (9, 2)]
    assert history("eval/val/mAP_0.25") == {(r["step"], r["results"]["val"]["mAP@0.25"]) for r in evals}
    assert history("eval/unusual/AP_0.25/table") == {(r["step"], r["results"]["unusual"]["AP@0.25"]["table"])
                                                    for r in evals}
    assert history("eval/val/AP_0.25/table") == set()  # None (no ground truth) is not a number
    [artifact] = client.list_artifacts(run.info.run_id, "checkpoints")
    assert artifact.path == "checkpoints/last.pt"
    local = client.download_artifacts(run.info.run_id, artifact.path, str(run_dir.parent))
    assert Path(local).read_bytes() == (run_dir / "checkpoints" / "last.pt").read_bytes()
    assert (run_dir / "mlartifacts").is_dir()  # beside the sqlite file, not in the working directory


def test_tensorboard_event_files_hold_each_step_once(tracked):
    run_dir, metrics, evals, _ = tracked
    events = event_accumulator.EventAccumulator(str(run_dir / "tensorboard" / "run"))
    events.Reload()
    for key in ("loss/total", "lr"):
        # the first session's steps 4-6 are purged by the second (purge_step), not shown twice
        assert [e.step for e in events.Scalars(key)] == list(range(1, 10))
        assert [e.value for e in events.Scalars(key)] == pytest.approx([row[key] for row in metrics], rel=1e-6)
    assert [(e.step, e.value) for e in events.Scalars("eval/val/mAP_0.25")] == [
        (r["step"], pytest.approx(r["results"]["val"]["mAP@0.25"])) for r in evals]


def test_csv_files_hold_each_step_once_and_the_hparams(tracked):
    run_dir, metrics, evals, _ = tracked
    folder = run_dir / "csv" / "run"
    rows = [line.split(",") for line in (folder / "scalars" / "loss" / "total.csv").read_text().splitlines()]
    assert [(int(step), float(value)) for step, value in rows] == [(row["step"], row["loss/total"]) for row in metrics]
    rows = (folder / "scalars" / "eval" / "val" / "AP_0.25" / "chair.csv").read_text().splitlines()
    assert rows == [f"{r['step']},{r['results']['val']['AP@0.25']['chair']}" for r in evals]
    assert "train.lr: 0.001" in (folder / "texts" / "hparams0.txt").read_text().splitlines()


def test_unknown_logger_names_are_a_config_error_listing_the_known_ones():
    from eon.experiment import load_experiment

    with pytest.raises(ConfigError, match="unknown logger.*'mlfow'.*known: csv, tensorboard, mlflow, wandb"):
        load_experiment("procedural_votenet", ["train.loggers=[mlfow]"])
    assert load_experiment("procedural_votenet", ["train.loggers=[csv,csv,mlflow]"]).train.loggers == ("csv", "mlflow")


def test_a_tracker_that_is_not_installed_is_one_line_naming_the_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "wandb", None)  # `import wandb` fails as if it were not installed
    with pytest.raises(ValueError, match=r"^train.loggers: wandb needs the wandb package .*pip install 'eon\[tracking\]'$"):
        make_trainer(tmp_path, loggers=("csv", "wandb")).fit(max_steps=1)
    assert not (tmp_path / "checkpoints" / "last.pt").exists()  # refused before training


def test_only_rank_0_tracks(tmp_path):
    trainer = make_trainer(tmp_path, loggers=("csv",))
    trainer.dist = DistInfo(rank=1, world_size=1)  # what rank 1 does, without a process group
    trainer.fit(max_steps=2)
    assert not (tmp_path / "csv").exists() and not (tmp_path / "tracking.json").exists()


def test_a_failing_tracker_warns_once_and_training_goes_on(tmp_path, monkeypatch):
    from torchrl.record.loggers import CSVLogger

    def broken(self, *args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(CSVLogger, "log_metrics", broken)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert make_trainer(tmp_path, loggers=("csv",)).fit()["step"] == 9
    failed = [str(w.message) for w in caught if "train.loggers" in str(w.message)]
    assert failed == ["train.loggers: csv failed (OSError: disk full); training goes on without it"]
    assert len(jsonl(tmp_path / "metrics.jsonl")) == 9


@pytest.mark.slow  # ~15 s: a detector's tiny training and a new MLflow store
def test_eon_train_with_mlflow_puts_the_run_its_curves_and_checkpoint_in_mlflow(tmp_path, monkeypatch):
    """The user's path: `eon train CONFIG train.loggers=[mlflow]`, read back as `mlflow ui` shows it."""
    from detectors.tiny import TINY_EVALUATED_TRAINING
    from eon.cli import main

    monkeypatch.setenv("MLFLOW_DISABLE_TELEMETRY", "true")
    run_dir = tmp_path / "p"
    assert main(["train", "procedural_votenet", *TINY_EVALUATED_TRAINING, "train.loggers=[mlflow]",
                 "--out", str(run_dir)]) == 0
    client = mlflow.MlflowClient(f"sqlite:///{run_dir / 'mlflow.db'}")
    [run] = client.search_runs([client.get_experiment_by_name("procedural_votenet").experiment_id])
    params = run.data.params
    assert (params["model.detector"], params["data.num_points"], params["train.loggers"]) == ("votenet", "2048", '["mlflow"]')
    assert params["model.aggregation_channels"] == "[16, 16]"

    def history(key):
        return [(m.step, m.value) for m in sorted(client.get_metric_history(run.info.run_id, key), key=lambda m: m.step)]

    metrics = jsonl(run_dir / "metrics.jsonl")
    assert history("loss/total") == [(row["step"], row["loss/total"]) for row in metrics] and len(metrics) == 4
    terms = {key for key in metrics[0] if key.startswith("loss/")}
    assert {"loss/vote", "loss/objectness", "loss/center"} <= terms <= set(run.data.metrics)  # every loss term
    evals = jsonl(run_dir / "eval.jsonl")
    for split in ("val", "unusual"):
        assert history(f"eval/{split}/mAP_0.25") == [(r["step"], r["results"][split]["mAP@0.25"]) for r in evals]
        for name, value in evals[-1]["results"][split]["AP@0.5"].items():  # AP per class
            assert dict(history(f"eval/{split}/AP_0.5/{name}")).get(evals[-1]["step"]) == value, name  # None: not logged
    [artifact] = client.list_artifacts(run.info.run_id, "checkpoints")
    assert artifact.path == "checkpoints/last.pt" and artifact.file_size == (run_dir / "checkpoints" / "last.pt").stat().st_size


def test_eon_train_with_a_tracker_not_installed_is_one_line(tmp_path, monkeypatch, capsys):
    from detectors.tiny import TINY_OVERRIDES
    from eon.cli import main

    monkeypatch.setitem(sys.modules, "wandb", None)
    assert main(["train", "procedural_votenet", *TINY_OVERRIDES, "train.loggers=[wandb]", "--max-steps", "1",
                 "--out", str(tmp_path / "w")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("eon train: error: train.loggers: wandb needs the wandb package")
    assert err.endswith("install the tracking extra: pip install 'eon[tracking]'\n")
