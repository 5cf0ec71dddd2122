"""Dashboards: blueprint views point at the entity paths the logging functions write."""

import pytest

rr = pytest.importorskip("rerun")
rrb = pytest.importorskip("rerun.blueprint")

from rerun.chunk import RrdReader  # noqa: E402

from dashboards import training  # noqa: E402
from dashboards.blueprints import (  # noqa: E402
    detection_view,
    metric_plot,
    monitor_blueprint,
    training_overview,
)


def _views(container):
    for part in container.contents:
        if hasattr(part, "contents") and not hasattr(part, "origin"):
            yield from _views(part)
        else:
            yield part


def test_metric_plot_contents_match_logged_paths(tmp_path):
    streams = [("run-a", 0), ("run-a", 1), ("run.b", 0)]
    name = "loss/AP@0.25 x"  # nests, and needs escaping
    path = tmp_path / "m.rrd"
    rec = rr.RecordingStream("test")
    rec.save(str(path))
    for run, rank in streams:
        training.log_metrics(rec, run, rank, 3, {name: 1.0})
    rec.flush()
    rec.disconnect()
    logged = {c.entity_path for c in RrdReader(str(path)).stream() if not c.is_static}
    wanted = {c.removeprefix("+ ") for c in metric_plot(name, streams).contents}
    assert wanted == logged and len(wanted) == 3


def test_overview_groups_losses_throughput_and_logs():
    streams = [("r", 0)]
    overview = training_overview(["loss/total", "loss/vote", "samples_per_s", "lr"], streams)
    views = list(_views(overview))
    names = [v.name for v in views]
    assert names[:4] == ["loss/total", "loss/vote", "samples_per_s", "lr"]
    grid = overview.contents[0]
    assert [v.name for v in grid.contents] == ["loss/total", "loss/vote"]
    logs = [v for v in views if isinstance(v, rrb.TextLogView)]
    assert {str(v.origin) for v in logs} == {"/workers", "/monitor/log"}
    # nothing seen yet: still a valid blueprint with a catch-all plot
    empty = list(_views(training_overview([], [])))
    assert any(isinstance(v, rrb.TimeSeriesView) for v in empty)


def test_detection_view_has_a_scene_per_stream():
    view = detection_view([("r", 0), ("r", 1)])
    scenes = [v for v in _views(view) if isinstance(v, rrb.Spatial3DView)]
    assert [str(v.origin) for v in scenes] == ["/scene/r/0", "/scene/r/1"]
    assert isinstance(monitor_blueprint(["loss"], [("r", 1), ("r", 0), ("r", 1)]), rrb.Blueprint)


def test_eval_table_markdown():
    table = training.eval_table(
        {"AP@0.25": {"chair": 0.5, "table": None}, "mAP@0.25": 0.5, "AR@0.25": None}
    )
    lines = table.splitlines()
    assert lines[0] == "| | chair | table |"
    assert lines[2] == "| AP@0.25 | 0.5 | - |"
    assert "| mAP@0.25 | 0.5 |" in lines and "| AR@0.25 | - |" in lines
