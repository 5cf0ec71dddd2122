"""Training runs of the study scripts (`bench/study.py`, `bench/study_outdoor.py`): one run is
trained once under a stated budget, evaluated on every eval split and reused afterwards.

Several processes may share one output folder: a run being trained by one is waited for by the
others (``<run>/.study.lock``, holding the pid of the process training it; a lock whose process is
gone is taken over, so a killed study is resumed by running it again).
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

from eon.experiment import load_experiment
from eon.pipeline import evaluate_splits, load_detector, train
from eon.locks import take_pid_lock

REPORT_ONLY = False  # --report-only: tabulate finished runs, train nothing


class NotRun(Exception):
    pass


def run(config_name: str, seed: int, epochs: int, out: Path, overrides=()) -> dict:
    """Train (or reuse) one run and return its evaluation on every eval split (``overrides``:
    extra key=value settings, applied before the budget's)."""
    run_dir = out / run_name(config_name, seed, epochs)
    result_file = run_dir / "study_eval.json"
    if not result_file.is_file():
        if REPORT_ONLY:
            raise NotRun(f"{config_name} seed {seed}")
        settings = [*overrides, *budget_overrides(config_name, seed, epochs)]
        _train_or_wait(config_name, settings, seed, epochs, run_dir, result_file)
    results = json.loads(result_file.read_text())
    trained = results.get("_meta", {}).get("epochs")
    if trained is not None and trained != epochs:  # a folder of a study that named runs by config and seed only
        raise ValueError(f"{run_dir} holds a {trained}-epoch run, this study asks for {epochs} epochs: "
                         f"rename the folder to {run_name(config_name, seed, trained)} or pass another --out")
    return with_logged_time(results, run_dir)


def finished(config_name: str, seed: int, epochs: int, out: Path) -> dict | None:
    """The evaluation of a finished run, or None (nothing is trained)."""
    result_file = out / run_name(config_name, seed, epochs) / "study_eval.json"
    return json.loads(result_file.read_text()) if result_file.is_file() else None


def extend(config_name: str, seed: int, epochs: int, to_epochs: int, out: Path, overrides=()) -> dict:
    """Continue the finished run (``config_name``, ``seed``, ``epochs``) to ``to_epochs`` at the
    last LR of its schedule (its LR-decay epochs and BN step stay those of ``epochs``) and return
    its evaluation on every eval split: whether a learning curve had flattened at ``epochs``.

    The continuation has a folder of its own, ``<run>_to<to_epochs>``, started from a copy of the
    run's last checkpoint and logs (so its eval.jsonl holds the whole curve); the run is left as
    it is. The run itself is trained first if it is missing."""
    if to_epochs <= epochs:
        raise ValueError(f"a continuation must go past the run's {epochs} epochs, got {to_epochs}")
    base_dir = out / run_name(config_name, seed, epochs)
    run_dir = out / continuation_name(config_name, seed, epochs, to_epochs)
    result_file = run_dir / "study_eval.json"
    if not result_file.is_file():
        if REPORT_ONLY:
            raise NotRun(f"{config_name} seed {seed} continued to {to_epochs} epochs")
        run(config_name, seed, epochs, out, overrides)

        def start_from_the_run():
            if not (run_dir / "checkpoints" / "last.pt").is_file():  # else: resume the continuation itself
                (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
                for log in ("metrics.jsonl", "eval.jsonl"):
                    if (base_dir / log).is_file():
                        shutil.copy2(base_dir / log, run_dir / log)
                shutil.copy2(base_dir / "checkpoints" / "last.pt", run_dir / "checkpoints" / "last.pt")

        settings = [*overrides, *budget_overrides(config_name, seed, epochs), f"train.epochs={to_epochs}"]
        _train_or_wait(config_name, settings, seed, to_epochs, run_dir, result_file, start_from_the_run)
    results = json.loads(result_file.read_text())
    return with_logged_time(results, run_dir)


def _train_or_wait(config_name, settings, seed, epochs, run_dir: Path, result_file: Path, before=None) -> None:
    """Train the run (config ``config_name`` with the overrides ``settings``; ``before()`` runs
    first, under the run's lock) and write ``result_file``, or wait for the process that is
    training it (several study processes may share --out)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    if not take_pid_lock(run_dir / ".study.lock"):
        print(f"[study] waiting for another process to finish {run_dir}", flush=True)
        while not result_file.is_file():
            if take_pid_lock(run_dir / ".study.lock"):  # that process was killed: train it here
                break
            time.sleep(10)
        else:
            return
    if before is not None:
        before()
    config = load_experiment(config_name, settings)
    tick = time.perf_counter()
    print(f"[study] training {config_name} seed {seed} ({epochs} epochs) in {run_dir}", flush=True)
    summary = train(config, run_dir, resume="auto")
    seconds = time.perf_counter() - tick  # the wall clock: kept only for a run without a training log
    detector = load_detector(config, summary["checkpoint"])
    results = evaluate_splits(detector, config)
    results["_meta"] = {"steps": summary["step"], "train_seconds": seconds, "seed": seed, "epochs": epochs,
                        "batch_size": config.train.batch_size}
    result_file.write_text(json.dumps(results, indent=1))


def with_logged_time(results: dict, run_dir: Path) -> dict:
    """``results`` with ``_meta.train_seconds`` taken from the run's training log when it has one:
    the wall-clock time of a resumed run counts only its last part, the log counts every step."""
    seconds = logged_training_seconds(run_dir / "metrics.jsonl", results.get("_meta", {}).get("batch_size", 8))
    if seconds is not None and "_meta" in results:
        results["_meta"]["train_seconds"] = seconds
    return results


def logged_training_seconds(metrics_file: Path, batch_size: int) -> float | None:
    """Seconds spent in training steps, from the throughput logged every few steps in
    ``metrics.jsonl`` (steps re-run after a resume count once, at their last logged speed);
    None without a log."""
    if not metrics_file.is_file():
        return None
    speed = {}
    for line in metrics_file.read_text().splitlines():
        try:
            record = json.loads(line)
            speed[int(record["step"])] = float(record["scenes_per_s"])
        except (ValueError, KeyError, TypeError):
            continue  # a line cut by a killed process
    seconds, previous = 0.0, 0
    for step in sorted(speed):
        if speed[step] > 0:
            seconds += (step - previous) * batch_size / speed[step]
        previous = step
    return seconds if speed else None


def run_name(config_name: str, seed: int | str, epochs: int) -> str:
    """The run's folder name: ``CONFIG_sSEED`` at the config's own epochs, ``CONFIG_eEPOCHS_sSEED``
    at another budget (so one study folder can hold both); ``seed="*"`` gives a glob of every seed."""
    if epochs == load_experiment(config_name).train.epochs:
        return f"{config_name}_s{seed}"
    return f"{config_name}_e{epochs}_s{seed}"


def continuation_name(config_name: str, seed: int, epochs: int, to_epochs: int) -> str:
    """The folder of the run's continuation from ``epochs`` to ``to_epochs`` (`extend`)."""
    return f"{run_name(config_name, seed, epochs)}_to{to_epochs}"


def budget_overrides(config_name: str, seed: int, epochs: int) -> list[str]:
    """Seed and epochs, with the LR-decay epochs and BN-momentum step scaled to the new length."""
    base = load_experiment(config_name).train
    scale = epochs / base.epochs
    decay = [max(1, round(e * scale)) for e in base.lr_decay_epochs]
    step = max(1, round(base.bn_momentum_step * scale))
    return [f"train.seed={seed}", f"train.epochs={epochs}", f"train.lr_decay_epochs={decay}",
            f"train.bn_momentum_step={step}"]
