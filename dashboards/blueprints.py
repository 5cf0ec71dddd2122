"""Rerun blueprints for the monitor: a training overview and a detection view.

Both are built from what the monitor has seen so far (metric names, ``(run, rank)`` streams),
so every metric gets its own plot overlaying all runs and ranks; the monitor re-sends the
blueprint when a new name or stream shows up. Entity paths come from ``dashboards.training``.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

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


def is_loss(name: str) -> bool:
    return "loss" in name.lower()


def is_throughput(name: str) -> bool:
    return any(hint in name.lower() for hint in THROUGHPUT_HINTS)


def metric_plot(name: str, streams: Sequence[Stream]) -> rrb.TimeSeriesView:
    """One time series of ``name`` overlaying every (run, rank)."""
    contents = [f"+ /{metric_entity(run, rank, name)}" for run, rank in streams]
    return rrb.TimeSeriesView(origin="/metrics", contents=contents or "$origin/**", name=name)


def training_overview(metric_names: Iterable[str] = (), streams: Sequence[Stream] = ()):
    """Loss curves (grid), throughput and other scalars, and the workers log."""
    names = sorted(set(metric_names))
    losses = [metric_plot(n, streams) for n in names if is_loss(n)]
    speed = [metric_plot(n, streams) for n in names if is_throughput(n) and not is_loss(n)]
    other = [metric_plot(n, streams) for n in names if not is_loss(n) and not is_throughput(n)]
    if not names:  # nothing seen yet: one plot of everything
        losses = [rrb.TimeSeriesView(origin="/metrics", name="metrics")]
    rows = [rrb.Grid(*losses, name="losses")]
    if speed or other:
        rows.append(rrb.Horizontal(*speed, *other, name="throughput and other"))
    logs = rrb.Horizontal(
        rrb.TextLogView(origin=f"/{WORKERS_LOG}", name="workers"),
        rrb.TextLogView(origin=f"/{MONITOR_LOG}", name="monitor"),
        column_shares=[3, 1],
    )
    return rrb.Vertical(*rows, logs, row_shares=[3] * len(rows) + [1], name="Training")


def detection_view(streams: Sequence[Stream] = ()):
    """3D probe scene with GT vs predicted boxes (a tab per stream) and per-class AP."""
    scenes = [
        rrb.Spatial3DView(origin=f"/{scene_entity(run, rank)}", name=f"{run} rank {rank}")
        for run, rank in streams
    ] or [rrb.Spatial3DView(origin="/scene", name="scene")]
    tables = [
        rrb.TextDocumentView(origin=f"/{eval_entity(run, rank, 'table')}", name=f"AP {run}/{rank}")
        for run, rank in streams
    ] or [rrb.TextDocumentView(origin="/eval", name="AP")]
    curves = rrb.TimeSeriesView(
        origin="/eval", contents=["+ $origin/**", f"- /{entity('eval')}/**/table"], name="eval"
    )
    return rrb.Horizontal(
        rrb.Tabs(*scenes),
        rrb.Vertical(rrb.Tabs(*tables), curves),
        column_shares=[2, 1],
        name="Detection",
    )


def monitor_blueprint(
    metric_names: Iterable[str] = (), streams: Sequence[Stream] = ()
) -> rrb.Blueprint:
    """The monitor's dashboard: the training overview and the detection view as two tabs."""
    streams = sorted(set(streams))
    return rrb.Blueprint(
        rrb.Tabs(training_overview(metric_names, streams), detection_view(streams)),
        collapse_panels=False,
    )
