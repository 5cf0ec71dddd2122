"""Dashboards: blueprint views point at the entity paths the logging functions write."""

import pytest
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from dashboards import training
from dashboards.blueprints import (
    axis_top,
    detection_view,
    eval_plots,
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


def test_overview_puts_the_total_loss_on_top_and_the_terms_below():
    streams = [("r", 0)]
    names = ["loss/total", "loss/vote", "loss/heading_class", "loss/heading_residual", "samples_per_s", "lr"]
    overview = training_overview(names, streams, {"lr": 0.002, "samples_per_s": 7.0})
    total, terms, others, logs = overview.contents
    assert total.name == "loss/total"
    # the terms keep their full names (two "loss/heading..." plots are told apart)
    assert [v.name for v in terms.contents] == ["loss/heading_class", "loss/heading_residual", "loss/vote"]
    assert [v.name for v in others.contents] == ["lr", "samples_per_s"]  # the learning rate first
    assert {str(v.origin) for v in logs.contents} == {"/workers", "/monitor/log"}
    assert all(isinstance(v, rrb.TextLogView) for v in logs.contents)
    # nothing seen yet: still a valid blueprint with a catch-all plot
    empty = list(_views(training_overview([], [])))
    assert any(isinstance(v, rrb.TimeSeriesView) for v in empty)


def test_axis_tops_are_round_and_above_the_value():
    assert axis_top(0.002) == pytest.approx(0.0025) and axis_top(7.0) == pytest.approx(8.0)
    assert axis_top(1.0) == pytest.approx(1.2) and axis_top(95.0) == pytest.approx(100.0)
    assert axis_top(0.0) == 1.0 and axis_top(float("nan")) == 1.0
    for value in (0.00031, 0.9, 3.3, 12.0, 4096.0):
        assert value < axis_top(value) <= 1.5 * value


def test_eval_plots_have_one_line_per_split_and_no_per_class_curves():
    names = ["val/mAP@0.25", "unusual/mAP@0.25", "val/mAP@0.5", "val/AR@0.25"]
    plots = eval_plots(names, [("r", 0)])
    assert [p.name for p in plots] == ["mAP@0.25 per split", "mAP@0.5 per split"]
    assert plots[0].contents == [r"+ /eval/r/0/unusual/mAP\@0.25", r"+ /eval/r/0/val/mAP\@0.25"]


def test_eval_table_has_classes_as_rows():
    results = {"val/mAP@0.25": 0.5, "val/AR@0.25": 0.75, "val/AP@0.25": {"chair": 0.5, "table": None},
               "unusual/mAP@0.25": 0.25, "unusual/AP@0.25": {"chair": 0.25, "table": 0.125}, "AR@0.25": None}
    lines = training.eval_table(results).splitlines()
    assert lines[0] == "| class | val/AP@0.25 | unusual/AP@0.25 |"  # a column per split
    assert lines[2] == "| chair | 0.500 | 0.250 |"
    assert lines[3] == "| table | - | 0.125 |"
    assert lines[4] == "| **mAP** | 0.500 | 0.250 |"
    assert lines[5] == "| **AR** | 0.750 | - |"
    assert lines[6:] == ["", "| metric | value |", "|---|---|", "| AR@0.25 | - |"]  # fits no column
