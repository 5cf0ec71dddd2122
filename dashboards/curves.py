"""Learning curves of finished runs, from their eval files: mAP vs step per detector, one plot per
split, as a rerun recording and the viewer's picture of it (the study's picture,
bench/learning_curve.py, and `eon runs --plot`).

A run directory's ``eval.jsonl`` has one line per evaluation during training:
``{"step", "epoch", "results": {split: {"mAP@0.25": fraction, ...}}}``. Entity layout::

    curves/<split>/<method>    Scalars (percent) on the "step" timeline, the mean over the runs
                               (seeds) that evaluated at that step
    curves/about               TextDocument: which runs, which metric
"""

from __future__ import annotations

import json
import statistics
from collections.abc import Mapping, Sequence
from pathlib import Path

import rerun as rr
import rerun.blueprint as rrb

from dashboards.blueprints import panels
from dashboards.scene import class_colors
from dashboards.training import entity

# one colour per detector in every picture (others: `class_colors`)
METHOD_COLORS = {"VoteNet": (240, 150, 40), "EON-VoteNet": (70, 150, 255)}


def eval_history(run_dir) -> list[dict]:
    """The evaluations recorded during training in ``run_dir/eval.jsonl`` ([] when there is none;
    a line cut by a kill is left out, as the trainer drops it when the run resumes)."""
    path = Path(run_dir) / "eval.jsonl"
    if not path.is_file():
        return []
    records = []
    for line in path.read_text().splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return records


def mean_curve(run_dirs: Sequence, split: str, key: str = "mAP@0.25") -> list[tuple[int, float, int]]:
    """(step, mean ``key`` of ``split`` over the runs evaluated at that step, number of runs), by step."""
    by_step: dict[int, list[float]] = {}
    for run_dir in run_dirs:
        for record in eval_history(run_dir):
            value = record["results"].get(split, {}).get(key)
            if value is not None:
                by_step.setdefault(record["step"], []).append(value)
    return [(step, statistics.mean(values), len(values)) for step, values in sorted(by_step.items())]


def percent(key: str, value: float) -> float:
    """An evaluation number in percent: the indoor evaluator's (``mAP@0.25``, ``AP@0.5``...) are
    fractions, the KITTI summary's (``mAP/3d_R40_moderate``) already percent."""
    return 100 * value if "@" in key else value


def curve_entity(split: str, method: str) -> str:
    return entity("curves", split, method)


def log_learning_curves(rec: rr.RecordingStream, runs: Mapping[str, Sequence], splits: Sequence[str],
                        key: str = "mAP@0.25") -> dict:
    """Log the mean curve of every method (``runs``: method -> run directories) on every split;
    returns {method: {split: curve}} (`mean_curve`)."""
    curves = {}
    for i, (method, run_dirs) in enumerate(runs.items()):
        color = METHOD_COLORS.get(method) or tuple(int(c) for c in class_colors(len(runs))[i])
        curves[method] = {split: mean_curve(run_dirs, split, key) for split in splits}
        for split, curve in curves[method].items():
            path = curve_entity(split, method)
            rec.log(path, rr.SeriesLines(colors=color, names=method, widths=2.5), static=True)
            rec.log(path, rr.SeriesPoints(colors=color, names=method, markers="circle", marker_sizes=4), static=True)
            for step, value, _ in curve:
                rec.set_time("step", sequence=step)
                rec.log(path, rr.Scalars(percent(key, value)))
    return curves


def learning_curve_blueprint(methods: Sequence[str], splits: Sequence[str], key: str = "mAP@0.25") -> rrb.Blueprint:
    """A plot per split (``key`` in percent, 0..100, vs step), a line per method; a note below."""
    plots = [
        rrb.TimeSeriesView(
            origin="/curves", contents=[f"+ /{curve_entity(split, m)}" for m in methods],
            name=f"{split} {key} (percent) vs training step", axis_y=rrb.ScalarAxis(range=(0.0, 100.0)),
            axis_x=rrb.TimeAxis(view_range=rrb.TimeRange(rrb.TimeRangeBoundary.absolute(seq=0),
                                                         rrb.TimeRangeBoundary.cursor_relative(seq=0))),
            plot_legend=rrb.PlotLegend("LeftTop"),
        )
        for split in splits
    ]  # fmt: skip
    about = rrb.TextDocumentView(origin="/curves/about", name="runs")
    return rrb.Blueprint(rrb.Vertical(rrb.Horizontal(*plots), about, row_shares=[6, 1]), *panels("step"))


def write_learning_curves(path, runs: Mapping[str, Sequence], splits: Sequence[str] = ("val", "unusual"),
                          key: str = "mAP@0.25") -> dict:
    """A .rrd file of `log_learning_curves` with its blueprint; returns the curves."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("eon_learning_curves")
    rec.save(str(path), default_blueprint=learning_curve_blueprint(list(runs), splits, key))
    curves = log_learning_curves(rec, runs, splits, key)
    cells = []
    for method, run_dirs in runs.items():
        counts = sorted({n for curve in curves[method].values() for _, _, n in curve})
        cells.append(f"**{method}** {' / '.join(map(str, counts)) or 0} ({', '.join(Path(d).name for d in run_dirs)})")
    folders = ", ".join(sorted({Path(d).parent.name for dirs in runs.values() for d in dirs}))
    text = f"Runs per point (the mean over their seeds), from {folders}: " + "; ".join(cells) + "."
    rec.log("curves/about", rr.TextDocument(text, media_type="text/markdown"), static=True)
    rec.flush()
    rec.disconnect()
    return curves


def learning_curve_picture(rrd, png, runs: Mapping[str, Sequence], splits: Sequence[str] = ("val", "unusual"),
                           key: str = "mAP@0.25", size: tuple[int, int] = (1200, 560)) -> dict:
    """`write_learning_curves` to ``rrd``, then what the rerun viewer shows of it to ``png``
    (`dashboards.screenshot.render`: needs Xvfb and a Vulkan driver); returns the curves."""
    from dashboards.screenshot import render

    curves = write_learning_curves(rrd, runs, splits, key)
    render(rrd, png, size=size)
    return curves
