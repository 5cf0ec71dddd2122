"""Rerun logging of training telemetry: metric curves, eval tables, config, the workers log.

Entity layout (``<run>``/``<rank>`` as in the zenoh keys; names split on ``/``, each part
escaped for rerun)::

    metrics/<run>/<rank>/<name>      Scalars on the "step" timeline
    eval/<run>/<rank>/<name>[/<cls>]  Scalars (e.g. val/mAP@0.25, and per-class AP curves)
    eval/<run>/<rank>/table          TextDocument, markdown table of the latest eval (classes as rows)
    config/<run>/<rank>              TextDocument, the run's config as JSON
    scene/<run>/<rank>               probe scene (dashboards/scene.py)
    workers                          TextLog: ranks joining / leaving, checkpoints
    monitor/log                      TextLog: the monitor's own warnings (malformed messages)

Every event is logged on the "step" timeline (the monitor sets it for the logs, too).

Every function takes the ``rr.RecordingStream`` to write to (no global recording).
"""

from __future__ import annotations

import json
from collections.abc import Mapping

import rerun as rr

WORKERS_LOG = "workers"
SERIES_COLORS = [(90, 170, 255), (255, 150, 60), (120, 210, 120), (230, 100, 200)]  # eval curves, by split
MONITOR_LOG = "monitor/log"


def entity(*parts: object) -> str:
    """Join parts into an entity path, escaping each (a metric name's ``/`` nests)."""
    pieces = []
    for part in parts:
        pieces.extend(str(part).split("/"))
    return "/".join(rr.escape_entity_path_part(p) for p in pieces if p)


def metric_entity(run: str, rank: int, name: str) -> str:
    return entity("metrics", run, rank, name)


def eval_entity(run: str, rank: int, name: str = "") -> str:
    return entity("eval", run, rank, name)


def scene_entity(run: str, rank: int) -> str:
    return entity("scene", run, rank)


def log_metrics(
    rec: rr.RecordingStream, run: str, rank: int, step: int, metrics: Mapping[str, float]
) -> None:
    """One scalar per metric at ``step``."""
    rec.set_time("step", sequence=step)
    for name, value in metrics.items():
        rec.log(metric_entity(run, rank, name), rr.Scalars(value))


def _cell(value: float | None, digits: str = ".4g") -> str:
    return "-" if value is None else format(value, digits)


def _summary_key(column: str, stat: str) -> str:
    """The flat result summarising a per-class column: ("val/AP@0.25", "mAP") -> "val/mAP@0.25"."""
    head, sep, tail = column.rpartition("/")
    return head + sep + stat + tail.removeprefix("AP")


def eval_table(results: Mapping) -> str:
    """Markdown: one row per class, one column per per-class result (e.g. "val/AP@0.25"), then a
    row of each column's mean (mAP) and recall (AR) where the results have them ("val/mAP@0.25",
    "val/AR@0.25"), values as the evaluator gives them (3 decimals); other flat results follow as a
    two-column table."""
    nested = {k: v for k, v in results.items() if isinstance(v, Mapping)}
    flat = {k: v for k, v in results.items() if not isinstance(v, Mapping)}
    lines = []
    if nested:
        columns = list(nested)
        classes = list(dict.fromkeys(c for v in nested.values() for c in v))
        lines.append("| class | " + " | ".join(columns) + " |")
        lines.append("|---" + "|--:" * len(columns) + "|")
        for cls in classes:
            lines.append(f"| {cls} | " + " | ".join(_cell(nested[c].get(cls), ".3f") for c in columns) + " |")
        for stat in ("mAP", "AR"):
            keys = [_summary_key(c, stat) for c in columns]
            if any(k in flat for k in keys):
                lines.append(f"| **{stat}** | " + " | ".join(_cell(flat.pop(k, None), ".3f") for k in keys) + " |")
        lines.append("")
    if flat:
        lines += ["| metric | value |", "|---|---|"]
        lines += [f"| {name} | {_cell(value)} |" for name, value in flat.items()]
    return "\n".join(lines)


def series_name(run: str, rank: int, name: str) -> str:
    """Legend entry of an eval curve: its split (the name without its last part), run and rank."""
    head = name.rpartition("/")[0] or name
    return f"{head} ({run}/{rank})"


def log_eval(rec: rr.RecordingStream, run: str, rank: int, step: int, results: Mapping) -> None:
    """Eval results at ``step``: scalars (None skipped; each flat one named by `series_name`, its
    colour by its place among the results: val and unusual differ) and a markdown table (`eval_table`)."""
    rec.set_time("step", sequence=step)
    flat = [name for name, value in results.items() if not isinstance(value, Mapping)]
    splits = list(dict.fromkeys(name.rpartition("/")[0] for name in flat))
    for name in flat:
        color = SERIES_COLORS[splits.index(name.rpartition("/")[0]) % len(SERIES_COLORS)]
        series = rr.SeriesLines(names=series_name(run, rank, name), colors=color, widths=2.0)
        rec.log(eval_entity(run, rank, name), series, static=True)
    for name, value in results.items():
        leaves = value.items() if isinstance(value, Mapping) else [("", value)]
        for cls, v in leaves:
            if v is not None:
                rec.log(entity("eval", run, rank, name, cls), rr.Scalars(v))
    text = f"**{run} rank {rank}, step {step}**\n\n" + eval_table(results)
    rec.log(eval_entity(run, rank, "table"), rr.TextDocument(text, media_type="text/markdown"))


def log_config(rec: rr.RecordingStream, run: str, rank: int, config: Mapping) -> None:
    """The run's config as a JSON code block (static: it does not change during a run)."""
    text = "```json\n" + json.dumps(config, indent=2, default=str) + "\n```"
    doc = rr.TextDocument(text, media_type="text/markdown")
    rec.log(entity("config", run, rank), doc, static=True)


def log_worker_event(rec: rr.RecordingStream, text: str, level: str = "INFO") -> None:
    """A line in the workers log (joins, leaves, checkpoints)."""
    rec.log(WORKERS_LOG, rr.TextLog(text, level=level))


def log_monitor_warning(rec: rr.RecordingStream, text: str) -> None:
    """A line in the monitor's own log (e.g. a malformed message that was skipped)."""
    rec.log(MONITOR_LOG, rr.TextLog(text, level="WARN"))
