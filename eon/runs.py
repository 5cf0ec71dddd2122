"""`eon runs DIR...`: training runs side by side. One table (the config's name, its status, steps,
epochs, training time, the final and best headline mAP of each evaluated split, and the settings
that differ from the shipped config of that name: the overrides it was trained with), and with
``--plot`` their learning curves on one picture (the study's curves, `dashboards.curves`).

What a run directory holds is the trainer's (`eon.train.trainer`): ``config.yaml``,
``checkpoints/last.pt`` (step, epoch, ``elapsed_s``), ``eval.jsonl`` (one line per evaluation
during training) and, while a training writes it, ``.train.lock``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch
import yaml

from dashboards.curves import eval_history, percent
from eon.config import flatten
from eon.experiment import config_dict, load_experiment
from eon.locks import live_holder
from eon.train.trainer import RUN_LOCK


@dataclass
class Run:
    """What a run directory says about its training."""

    path: Path
    config: dict  # config.yaml
    step: int | None  # of checkpoints/last.pt; None: no checkpoint (yet)
    epoch: int | None  # epochs done
    elapsed_s: float | None  # None: a checkpoint older than the trainer's clock
    training: bool  # a live process holds the run directory
    evals: list[dict]  # eval.jsonl

    @property
    def name(self) -> str:
        return str(self.config.get("name", "?"))

    @property
    def epochs(self) -> int | None:
        return (self.config.get("train") or {}).get("epochs")

    @property
    def status(self) -> str:
        if self.training:
            return "training"
        if self.step is None:
            return "no checkpoint"
        return "finished" if self.epochs is not None and self.epoch >= self.epochs else "stopped"


def read_run(path: Path) -> Run | None:
    """The run in ``path``; None when it is not a run directory (no config.yaml)."""
    path = Path(path)
    if not (path / "config.yaml").is_file():
        return None
    config = yaml.safe_load((path / "config.yaml").read_text()) or {}
    step = epoch = elapsed = None
    try:  # mmap: the position without reading the weights
        state = torch.load(path / "checkpoints" / "last.pt", map_location="cpu", weights_only=True, mmap=True)
        step, epoch, elapsed = state["step"], state["epoch"], state.get("elapsed_s")
    except (OSError, RuntimeError, KeyError, ValueError):
        pass  # no (readable) checkpoint: its status says so
    return Run(path, config, step, epoch, elapsed, live_holder(path / RUN_LOCK) is not None, eval_history(path))


def changed_settings(config: dict) -> list[str] | None:
    """``key=value`` for each setting of a run's config that differs from the shipped config of its
    name (with the run's ``data.root``); None when there is no such shipped config to compare with."""
    root = (config.get("data") or {}).get("root")
    try:
        shipped = config_dict(load_experiment(str(config.get("name")), [f"data.root={json.dumps(root)}"] if root else []))
    except (ValueError, TypeError):  # ConfigError included: not a shipped config, or one that no longer loads
        return None
    shipped = flatten(json.loads(json.dumps(shipped, default=str)))  # tuples -> lists, as in config.yaml
    missing = object()
    return [f"{key}={value if isinstance(value, str) else json.dumps(value, separators=(',', ':'))}"
            for key, value in flatten(config).items() if shipped.get(key, missing) != value]


def headline(results: dict) -> str | None:
    """A split's main number: its first mAP (mAP@<first IoU> indoor, mAP/3d_R40_moderate outdoor)."""
    return next((key for key in results if key.startswith("mAP")), None)


def split_scores(evals: list[dict], split: str) -> tuple[float, float, int] | None:
    """(final, best, step of the best) headline mAP of ``split`` in percent over a run's evaluations."""
    scored = []
    for record in evals:
        results = record["results"].get(split, {})
        key = headline(results)
        if key is not None and results[key] is not None:
            scored.append((percent(key, results[key]), record["step"]))
    if not scored:
        return None
    best = max(scored, key=lambda pair: pair[0])
    return scored[-1][0], best[0], best[1]


def duration(seconds: float | None) -> str:
    if seconds is None:
        return "-"
    minutes, s = divmod(round(seconds), 60)
    hours, m = divmod(minutes, 60)
    return f"{hours}h{m:02d}m" if hours else f"{m}m{s:02d}s" if m else f"{s}s"


def evaluated_splits(runs: list[Run]) -> list[str]:
    """The splits any of ``runs`` was evaluated on, in the order they first appear."""
    return list(dict.fromkeys(split for run in runs for record in run.evals for split in record["results"]))


def format_runs(runs: list[Run]) -> str:
    """The table of ``runs`` (mAP in percent), with lines saying what it shows."""
    splits = evaluated_splits(runs)
    header = ["run", "config", "status", "steps", "epochs", "time"]
    header += [f"{split} {which}" for split in splits for which in ("final", "best")] + ["changed settings"]
    rows, notes = [], []
    for run in runs:
        row = [str(run.path), run.name, run.status, "-" if run.step is None else str(run.step),
               f"{'-' if run.epoch is None else run.epoch}/{run.epochs or '-'}", duration(run.elapsed_s)]
        for split in splits:
            scores = split_scores(run.evals, split)
            row += ["-", "-"] if scores is None else [f"{scores[0]:.1f}", f"{scores[1]:.1f} @{scores[2]}"]
        changed = changed_settings(run.config)
        rows.append(row + ["?" if changed is None else " ".join(changed) or "-"])
    widths = [max(len(row[i]) for row in [header, *rows]) for i in range(len(header))]
    lines = ["  ".join(cell.ljust(width) for cell, width in zip(row, widths)).rstrip() for row in [header, *rows]]
    lines.insert(1, "  ".join("-" * width for width in [*widths[:-1], len(header[-1])]))
    metrics = sorted({headline(results) for run in runs for record in run.evals
                      for results in record["results"].values()} - {None})
    if metrics:
        notes.append(f"mAP in percent ({', '.join(metrics)}); best: the highest and the step it was reached at")
    if any(run.step is not None and run.elapsed_s is None for run in runs):
        notes.append("time -: a checkpoint from before EON kept the training time")
    if "?" in [row[-1] for row in rows]:
        notes.append("changed settings ?: no shipped config of that name to compare with")
    return "\n".join([*lines, *notes])


def plot_runs(runs: list[Run], out: Path) -> Path:
    """The runs' learning curves (headline mAP vs step, a plot per split, a line per run) as a
    rerun recording (``out`` .rrd) or the viewer's picture of it (.png, the recording beside it)."""
    from dashboards.curves import learning_curve_picture, write_learning_curves
    from dashboards.screenshot import missing_renderer

    if out.suffix not in (".rrd", ".png") or out.is_dir():
        raise ValueError(f"--plot {out}: give a file name ending in .rrd (a rerun recording) or .png (a picture)")
    evaluated = [run for run in runs if run.evals]
    if not evaluated:
        raise ValueError("--plot: none of these runs was evaluated during training (no eval.jsonl lines)")
    names = [run.path.name for run in evaluated]
    curves = {name if names.count(name) == 1 else str(run.path): [run.path] for name, run in zip(names, evaluated)}
    key = headline(next(iter(evaluated[0].evals[0]["results"].values())))
    splits = evaluated_splits(evaluated)
    if out.suffix == ".rrd":
        write_learning_curves(out, curves, splits, key)
        return out
    reason = missing_renderer()
    if reason:
        raise ValueError(f"--plot {out}: the rerun viewer cannot draw a picture here ({reason}); write the "
                         f"recording instead (--plot {out.with_suffix('.rrd')}) and open it with rerun")
    learning_curve_picture(out.with_suffix(".rrd"), out, curves, splits, key)
    return out


def runs_report(paths, plot: str | None = None) -> str:
    """`eon runs`: the table of the run directories among ``paths`` (a folder of run directories
    stands for them; other paths are named and left out); with ``plot`` also their learning
    curves in that file."""
    runs, skipped = [], []
    for path in map(Path, paths):
        run = read_run(path)
        inner = [] if run or not path.is_dir() else [r for r in map(read_run, sorted(path.iterdir())) if r]
        runs += [run] if run else inner
        skipped += [] if run or inner else [path]
    if not runs:
        raise ValueError(f"no run directory (a folder with config.yaml) among {', '.join(map(str, paths))}")
    text = format_runs(runs)
    if skipped:
        text += f"\nleft out (not run directories): {', '.join(map(str, skipped))}"
    if plot is not None:
        text += f"\nwrote {plot_runs(runs, Path(plot))}"
    return text
