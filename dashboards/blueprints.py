"""Rerun blueprints: the monitor's training and detection views, and the demo's side-by-side view.

The monitor's blueprint is built from what it has seen so far (metric and eval names, ``(run,
rank)`` streams, the largest value of each non-loss metric), so every metric gets its own plot
overlaying all runs and ranks; the monitor re-sends the blueprint when a new name or stream shows
up. It opens on the "step" timeline at the latest step. Entity paths come from
``dashboards.training``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence

import rerun.blueprint as rrb

from dashboards.training import (
    MONITOR_LOG,
    WORKERS_LOG,
    entity,
    eval_entity,
    metric_entity,
    scene_entity,
)

Stream = tuple[str, int]  # (run, rank)
THROUGHPUT_HINTS = ("throughput", "per_s", "per_sec", "/s", "fps", "time")
TOTAL_LOSS = "loss/total"
NICE_STEPS = (1.0, 1.2, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0)


def is_loss(name: str) -> bool:
    return "loss" in name.lower()


def is_throughput(name: str) -> bool:
    return any(hint in name.lower() for hint in THROUGHPUT_HINTS)


def axis_top(value: float) -> float:
    """A round number a little above ``value`` (the top of a y axis that starts at 0); 1 for
    values <= 0. Grows in few steps, so the monitor re-sends its blueprint rarely."""
    if not value > 0 or not math.isfinite(value):
        return 1.0
    scale = 10.0 ** math.floor(math.log10(value * 1.05))
    return next(s * scale for s in NICE_STEPS if s * scale >= value * 1.05)


def panels(timeline: str | None = "step") -> list:
    """Side panels collapsed (the views get the room); the time panel on ``timeline`` following
    the latest time: paused there for a finished recording, moving on with a live one."""
    parts = [rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed")]
    if timeline is None:
        return [*parts, rrb.TimePanel(state="hidden")]
    return [*parts, rrb.TimePanel(state="collapsed", timeline=timeline, play_state="following")]


def metric_plot(name: str, streams: Sequence[Stream], top: float | None = None) -> rrb.TimeSeriesView:
    """One time series of ``name`` overlaying every (run, rank); with ``top``, the y axis is
    0..top (a constant learning rate then reads as its value, not as a line at 0)."""
    contents = [f"+ /{metric_entity(run, rank, name)}" for run, rank in streams]
    return rrb.TimeSeriesView(
        origin="/metrics", contents=contents or "$origin/**", name=name,
        axis_y=None if top is None else rrb.ScalarAxis(range=(0.0, top)),
        plot_legend=rrb.PlotLegend(visible=len(streams) > 1),  # one stream: the title says it all
    )  # fmt: skip


def training_overview(
    metric_names: Iterable[str] = (), streams: Sequence[Stream] = (), metric_max: Mapping[str, float] = {}
):
    """The total loss on top, the loss terms in a grid below, then learning rate, throughput and
    the other scalars on axes from 0, and the workers and monitor logs."""
    names = sorted(set(metric_names))
    losses = [n for n in names if is_loss(n)]
    total = [n for n in losses if n == TOTAL_LOSS] or losses[:1]
    terms = [n for n in losses if n not in total]
    others = sorted((n for n in names if not is_loss(n)), key=lambda n: (not n.startswith("lr"), not is_throughput(n), n))
    rows, shares = [], []
    if not names:  # nothing seen yet: one plot of everything
        rows, shares = [rrb.TimeSeriesView(origin="/metrics", name="metrics")], [4]
    if total:
        rows.append(metric_plot(total[0], streams))
        shares.append(2)
    if terms:  # at most 4 columns, and rows as full as they can be (9 terms: 3 x 3)
        grid_rows = math.ceil(len(terms) / 4)
        plots = [metric_plot(n, streams) for n in terms]
        rows.append(rrb.Grid(*plots, grid_columns=math.ceil(len(terms) / grid_rows), name="loss terms"))
        shares.append(1.1 * grid_rows)
    if others:
        plots = [metric_plot(n, streams, axis_top(metric_max.get(n, 0.0))) for n in others]
        rows.append(rrb.Horizontal(*plots, name="learning rate, throughput, other"))
        shares.append(1.5)
    # the lines are in step order and say their step where it matters; the narrow time columns
    # would only show "#1..."
    columns = rrb.TextLogColumns(
        timeline_columns=[rrb.encodings.TimelineColumn(t, visible=False) for t in ("step", "wall_time")],
        text_log_columns=["LogLevel", "Body"],
    )  # fmt: skip
    logs = rrb.Horizontal(
        rrb.TextLogView(origin=f"/{WORKERS_LOG}", name="workers", columns=columns),
        rrb.TextLogView(origin=f"/{MONITOR_LOG}", name="monitor (skipped messages)", columns=columns),
        column_shares=[2, 1],
    )
    return rrb.Vertical(*rows, logs, row_shares=[*shares, 1.8], name="Training")


def eval_plots(eval_names: Iterable[str], streams: Sequence[Stream]) -> list[rrb.TimeSeriesView]:
    """One plot per mean AP (e.g. "mAP@0.25") with a line per split (and run, rank): the eval
    names are the flat ones of the monitor, e.g. "val/mAP@0.25", "unusual/mAP@0.25"."""
    names = sorted(n for n in set(eval_names) if n.rsplit("/", 1)[-1].startswith("mAP"))
    plots = []
    for metric in sorted({n.rsplit("/", 1)[-1] for n in names}):
        same = [n for n in names if n.rsplit("/", 1)[-1] == metric]
        contents = [f"+ /{eval_entity(run, rank, n)}" for run, rank in streams for n in same]
        plots.append(rrb.TimeSeriesView(origin="/eval", contents=contents, name=f"{metric} per split",
                                        plot_legend=rrb.PlotLegend("LeftTop")))
    return plots


def detection_view(streams: Sequence[Stream] = (), eval_names: Iterable[str] = ()):
    """3D probe scene with GT vs predicted boxes (a tab per stream), the per-class AP table of the
    latest evaluation and the mAP curves per split."""
    scenes = [
        rrb.Spatial3DView(origin=f"/{scene_entity(run, rank)}", name=f"{run} rank {rank}")
        for run, rank in streams
    ] or [rrb.Spatial3DView(origin="/scene", name="scene")]
    tables = [
        rrb.TextDocumentView(origin=f"/{eval_entity(run, rank, 'table')}", name=f"AP {run}/{rank}")
        for run, rank in streams
    ] or [rrb.TextDocumentView(origin="/eval", name="AP")]
    curves = eval_plots(eval_names, streams) or [rrb.TimeSeriesView(origin="/eval", contents=[], name="mAP per split")]
    return rrb.Horizontal(
        rrb.Tabs(*scenes),
        rrb.Vertical(rrb.Tabs(*tables), rrb.Horizontal(*curves), row_shares=[3, 2]),
        column_shares=[1, 1],
        name="Detection",
    )


def monitor_blueprint(
    metric_names: Iterable[str] = (),
    streams: Sequence[Stream] = (),
    eval_names: Iterable[str] = (),
    metric_max: Mapping[str, float] = {},
    active_tab: int = 0,
) -> rrb.Blueprint:
    """The monitor's dashboard: the training overview and the detection view as two tabs
    (``active_tab`` 0: training, 1: detection)."""
    streams = sorted(set(streams))
    tabs = rrb.Tabs(training_overview(metric_names, streams, metric_max), detection_view(streams, eval_names),
                    active_tab=active_tab)
    return rrb.Blueprint(tabs, *panels("step"))


# ---------------------------------------------------------------------------- demo

DEMO = "demo"  # entity root of the demo recording: points, gt, <model>/pred


def demo_pred_entity(method: str) -> str:
    return entity(DEMO, method, "pred")


def demo_blueprint(methods: Sequence[str], eye: tuple, titles: Mapping[str, str] = {}) -> rrb.Blueprint:
    """One 3D view per model, side by side, all from the camera ``eye`` = (position, look_target):
    the room's points, the ground truth and that model's detections; a legend below."""
    position, target = eye
    views = [
        rrb.Spatial3DView(
            origin=f"/{DEMO}",
            contents=[f"+ /{DEMO}/points", f"+ /{DEMO}/gt", f"+ /{demo_pred_entity(m)}"],
            name=titles.get(m, m),
            eye_controls=rrb.EyeControls3D(kind="Orbital", position=position, look_target=target, eye_up=(0, 0, 1)),
            line_grid=rrb.LineGrid3D(visible=False),
        )
        for m in methods
    ]
    legend = rrb.TextDocumentView(origin=f"/{DEMO}/legend", name="how to read it")
    return rrb.Blueprint(rrb.Vertical(rrb.Horizontal(*views), legend, row_shares=[9, 1]), *panels(None))
