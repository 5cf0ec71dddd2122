"""What the pictures need, read back from the recordings and their blueprints (rerun's RrdReader):
the demo's views per model, the training dashboard's step timeline and layout, the eval table, the
study's learning curves; and, where the viewer can render here, one real screenshot."""

import json
import uuid

import numpy as np
import pytest
import rerun as rr
import torch
from rerun.chunk import RrdReader
from torch import nn

from test_monitor import read_rrd

from dashboards import training
from dashboards.blueprints import monitor_blueprint
from dashboards.curves import write_learning_curves
from dashboards.scene import TRUTH_COLOR
from eon.demo import write_recording
from eon.experiment import load_experiment

SKIP = ("log_time", "log_tick", "rerun.controls.RowId")


def blueprint_parts(path) -> dict[str, dict]:
    """The last blueprint in an .rrd/.rbl: entity path -> {component: latest value}."""
    reader = RrdReader(str(path))
    store = reader.blueprints()[-1]
    parts: dict[str, dict] = {}
    for chunk in reader.stream(store=store):
        batch = chunk.to_record_batch()
        columns = {n: batch.column(n).to_pylist() for n in batch.schema.names if n not in SKIP}
        times = columns.pop("blueprint", [0] * batch.num_rows)
        for i, t in enumerate(times):
            entry = parts.setdefault(chunk.entity_path, {})
            for name, values in columns.items():
                if values[i] is not None and t >= entry.get((name, "t"), -1):
                    entry[name], entry[(name, "t")] = values[i], t
    return parts


def one(values):
    """A blueprint component's value: its single instance (lists of several stay lists)."""
    return values[0] if isinstance(values, list) and len(values) == 1 else values


def views(path) -> list[dict]:
    """The views of the last blueprint, in layout order (depth first): {kind, name, origin,
    contents, "<Archetype>:<field>": value for the view's properties}, and "tab": 0-based index
    of the top-level tab (if the viewport is a tab container) it is in."""
    parts = blueprint_parts(path)

    def node(ref: str, tab):
        entry = parts[f"/{ref}"]
        if ref.startswith("container/"):
            tabs = tab is None and one(entry["ContainerBlueprint:container_kind"]) == 1
            for i, child in enumerate(entry.get("ContainerBlueprint:contents", [])):
                yield from node(child, i if tabs else tab)
            return
        view = {"kind": one(entry["ViewBlueprint:class_identifier"]), "name": one(entry.get("ViewBlueprint:display_name")),
                "origin": one(entry["ViewBlueprint:space_origin"]), "tab": tab,
                "contents": parts.get(f"/{ref}/ViewContents", {}).get("ViewContents:query")}
        for path_, props in parts.items():
            if path_.startswith(f"/{ref}/") and not path_.endswith("/ViewContents"):
                view.update({k: one(v) for k, v in props.items() if isinstance(k, str)})
        yield view

    root = one(parts["/viewport"]["ViewportBlueprint:root_container"])
    return list(node(f"container/{uuid.UUID(bytes=bytes(root))}", None))


def panel(path, name: str) -> dict:
    return {k: one(v) for k, v in blueprint_parts(path).get(f"/{name}", {}).items() if isinstance(k, str)}


def temporal_rows(path):
    """(entity path, columns) of every non-static chunk of the recording."""
    for chunk in RrdReader(str(path)).stream():
        if not chunk.is_static:
            yield chunk.entity_path, chunk.to_record_batch()


# ---------------------------------------------------------------------------- demo


class FixedDetections(nn.Module):
    """A detector stub: the same boxes for every room (``scores`` decide what the demo keeps)."""

    def __init__(self, scores, labels):
        super().__init__()
        self.scores, self.labels = torch.tensor(scores), torch.tensor(labels)

    def forward(self, td):
        b, k = td.batch_size[0], len(self.scores)
        boxes = torch.tensor([[0.5 * i, 0.0, 0.5, 0.6, 0.6, 0.9, 0.1 * i] for i in range(k)])
        td.set(("detection", "boxes"), boxes.expand(b, k, 7))
        td.set(("detection", "scores"), self.scores.expand(b, k))
        td.set(("detection", "labels"), self.labels.expand(b, k))
        td.set(("detection", "mask"), torch.ones(b, k, dtype=torch.bool))
        return td


@pytest.fixture(scope="module")
def demo_rrd(tmp_path_factory):
    config = load_experiment("demo_eon_votenet", ["data.procedural.num_val_scenes=3"])
    detectors = {"VoteNet": FixedDetections([0.9, 0.6, 0.2], [0, 1, 2]),
                 "EON-VoteNet": FixedDetections([0.8, 0.7, 0.65, 0.1], [2, 0, 1, 3])}
    return write_recording(tmp_path_factory.mktemp("demo") / "demo.rrd", detectors, config, score_threshold=0.5)


def test_demo_draws_the_truth_once_and_each_models_kept_detections(demo_rrd):
    rows = read_rrd(demo_rrd)
    assert {"/demo/points", "/demo/gt", "/demo/VoteNet/pred", "/demo/EON-VoteNet/pred"} <= set(rows)
    assert not [e for e in rows if e.endswith("/gt") and e != "/demo/gt"]  # the truth is drawn once
    (gt,) = rows["/demo/gt"]
    assert gt["Boxes3D:colors"] == [int.from_bytes(bytes([*TRUTH_COLOR, 255]), "big")]  # white, not by class
    assert gt["Boxes3D:show_labels"] == [False] and len(gt["Boxes3D:centers"]) > 0
    (pred,) = rows["/demo/VoteNet/pred"]
    assert pred["Boxes3D:labels"] == ["chair 0.90", "table 0.60"]  # score >= 0.5, "class score"
    assert pred["Boxes3D:class_ids"] == [0, 1] and pred.get("Boxes3D:colors") is None  # class colours
    assert rows["/demo/EON-VoteNet/pred"][0]["Boxes3D:labels"] == ["cabinet 0.80", "chair 0.70", "table 0.65"]


def test_demo_blueprint_has_a_view_per_model_from_the_same_camera(demo_rrd):
    spatial = [v for v in views(demo_rrd) if v["kind"] == "3D"]
    assert [v["name"] for v in spatial] == ["VoteNet: 2 detections scoring >= 0.50",
                                            "EON-VoteNet: 3 detections scoring >= 0.50"]
    for view, own, other in zip(spatial, ("VoteNet", "EON-VoteNet"), ("EON-VoteNet", "VoteNet")):
        assert f"+ /demo/{own}/pred" in view["contents"] and "+ /demo/gt" in view["contents"]
        assert not any(f"/demo/{other}/" in c for c in view["contents"])
    eyes = [(v["EyeControls3D:position"], v["EyeControls3D:look_target"]) for v in spatial]
    assert eyes[0] == eyes[1] and eyes[0][0] != eyes[0][1]
    (legend,) = read_rrd(demo_rrd)["/demo/legend"]
    assert "White wireframes" in legend["TextDocument:text"][0]


class TruthAndFalseAlarms(nn.Module):
    """A detector stub: every ground-truth box of the batch (exact, so a true positive at any IoU
    threshold) and ``false_alarms`` boxes far from every room (false positives), each detection
    with its own score; ``self.detections`` keeps (room, score, is a true positive) of the last call."""

    def __init__(self, truth_scores, false_alarms):
        super().__init__()
        self.truth_scores, self.false_alarms = list(truth_scores), list(false_alarms)

    def forward(self, td):
        b, m = td["gt", "mask"].shape
        k = m + len(self.false_alarms)
        boxes, scores = torch.zeros(b, k, 7), torch.zeros(b, k)
        labels, mask = torch.zeros(b, k, dtype=torch.long), torch.zeros(b, k, dtype=torch.bool)
        boxes[:, :m], labels[:, :m], mask[:, :m] = td["gt", "boxes"], td["gt", "labels"], td["gt", "mask"]
        truth = iter(self.truth_scores)
        self.detections = []
        for room in range(b):
            for j in torch.nonzero(td["gt", "mask"][room])[:, 0].tolist():
                scores[room, j] = next(truth)
                self.detections.append((room, float(scores[room, j]), True))
        for i, score in enumerate(self.false_alarms):  # all in room 0, 100 m away, 1 m apart
            boxes[0, m + i] = torch.tensor([100.0 + i, 100.0, 0.5, 0.5, 0.5, 0.5, 0.0])
            scores[0, m + i], mask[0, m + i] = score, True
            self.detections.append((0, float(scores[0, m + i]), False))
        td.set(("detection", "boxes"), boxes)
        td.set(("detection", "scores"), scores)
        td.set(("detection", "labels"), labels)
        td.set(("detection", "mask"), mask)
        return td


def best_f1_threshold(detections, num_truth) -> float:
    """The score threshold of best F1 = 2 TP / (kept + ground truth), keeping the detections that
    score at least it; on a tie the higher threshold."""
    def f1(threshold):
        kept = [tp for _, score, tp in detections if score >= threshold]
        return 2 * sum(kept) / (len(kept) + num_truth)

    return max(sorted({s for _, s, _ in detections}, reverse=True), key=f1)


def test_demo_keeps_each_models_best_f1_detections_by_default(tmp_path):
    config = load_experiment("demo_eon_votenet", ["data.procedural.num_val_scenes=3"])
    # true positives at 0.98, 0.96, ... (distinct, two decimals as the view's title prints them),
    # false alarms: 2 above most of them, and 3 between each of the lower ones: F1 peaks in between
    truth = [round(0.98 - 0.02 * i, 2) for i in range(40)]
    alarms = [0.997, 0.993] + [round(s - 0.004 - 0.003 * j, 3) for s in truth[12:30] for j in range(3)]
    detector = TruthAndFalseAlarms(truth, alarms)
    rrd = write_recording(tmp_path / "d.rrd", {"VoteNet": detector}, config)
    num_truth = sum(tp for _, _, tp in detector.detections)
    assert 12 < num_truth <= len(truth), num_truth  # some of the lower true positives are there
    expected = best_f1_threshold(detector.detections, num_truth)
    assert expected not in (max(truth), min(s for _, s, tp in detector.detections if tp))  # not an end
    (view,) = [v for v in views(rrd) if v["kind"] == "3D"]
    kept_in_room = [s for room, s, _ in detector.detections if room == 0 and s >= expected]
    assert view["name"] == f"VoteNet: {len(kept_in_room)} detections scoring >= {expected:.2f}"
    (pred,) = read_rrd(rrd)["/demo/VoteNet/pred"]
    assert sorted(label.rsplit(" ", 1)[1] for label in pred["Boxes3D:labels"]) == sorted(f"{s:.2f}" for s in kept_in_room)


# ---------------------------------------------------------------------------- training dashboard

LOSSES = ["loss/total", "loss/vote", "loss/heading_class", "loss/heading_residual"]


@pytest.fixture(scope="module")
def training_rrd(tmp_path_factory):
    """What the monitor writes for one rank: metrics each step, two evaluations, worker events."""
    path = tmp_path_factory.mktemp("training") / "training.rrd"
    rec = rr.RecordingStream("eon-monitor")
    rec.save(str(path))
    eval_names = set()
    for step in range(1, 11):
        metrics = {name: 10.0 / step + i for i, name in enumerate(LOSSES)} | {"lr": 0.002, "scenes_per_s": 6.0}
        training.log_metrics(rec, "r", 0, step, metrics)
        if step in (5, 10):
            results = {f"{split}/mAP@0.25": 0.01 * step for split in ("val", "unusual")}
            results |= {f"{split}/AP@0.25": {"chair": 0.02 * step, "table": 0.0} for split in ("val", "unusual")}
            training.log_eval(rec, "r", 0, step, results)
            eval_names |= {n for n, v in results.items() if not isinstance(v, dict)}
    rec.send_blueprint(monitor_blueprint([*LOSSES, "lr", "scenes_per_s"], [("r", 0)], eval_names,
                                         {"lr": 0.002, "scenes_per_s": 6.0}))
    rec.flush()
    rec.disconnect()
    return path


def test_training_opens_on_the_step_timeline_at_the_latest_step(training_rrd):
    time_panel = panel(training_rrd, "time_panel")
    assert time_panel["TimePanelBlueprint:timeline"] == "step"
    assert time_panel["TimePanelBlueprint:play_state"] == 3  # following: the latest step, not the first


def test_training_tab_layout(training_rrd):
    tab = [v for v in views(training_rrd) if v["tab"] == 0]
    plots = [v for v in tab if v["kind"] == "TimeSeries"]
    assert plots[0]["name"] == "loss/total"  # on top, then the terms with their full names
    assert [p["name"] for p in plots[1:4]] == ["loss/heading_class", "loss/heading_residual", "loss/vote"]
    lr = next(p for p in plots if p["name"] == "lr")
    assert lr["ScalarAxis:range"] == pytest.approx([0.0, 0.0025])  # 0.002 reads as 0.002, not as 0
    assert next(p for p in plots if p["name"] == "scenes_per_s")["ScalarAxis:range"] == pytest.approx([0.0, 8.0])
    logs = [v for v in tab if v["kind"] == "TextLog"]
    assert [v["origin"] for v in logs] == ["/workers", "/monitor/log"]


def test_detection_tab_has_map_per_split_and_a_table_with_classes_as_rows(training_rrd):
    tab = [v for v in views(training_rrd) if v["tab"] == 1]
    (curves,) = [v for v in tab if v["kind"] == "TimeSeries"]
    assert curves["contents"] == [r"+ /eval/r/0/unusual/mAP\@0.25", r"+ /eval/r/0/val/mAP\@0.25"]  # 2 lines
    rows = read_rrd(training_rrd)
    series = {e: next(r for r in rows[rf"/eval/r/0/{e}/mAP\@0.25"] if r.get("SeriesLines:names")) for e in ("val", "unusual")}
    assert series["val"]["SeriesLines:names"] == ["val (r/0)"]  # legend: the split
    assert series["val"]["SeriesLines:colors"] != series["unusual"]["SeriesLines:colors"]
    assert [r["Scalars:scalars"] for r in rows[r"/eval/r/0/val/mAP\@0.25"] if "Scalars:scalars" in r] == \
        [[0.05], [0.1]]
    (table,) = [v for v in tab if v["kind"] == "TextDocument"]
    text = rows[table["origin"]][-1]["TextDocument:text"][0]
    assert "step 10" in text
    lines = text.splitlines()
    header = next(i for i, line in enumerate(lines) if line.startswith("| class"))
    assert lines[header] == "| class | val/AP@0.25 | unusual/AP@0.25 |"
    assert [line.split(" | ")[0] for line in lines[header + 2:header + 5]] == ["| chair", "| table", "| **mAP**"]


def test_every_logged_training_event_is_on_the_step_timeline(training_rrd):
    for entity_path, batch in temporal_rows(training_rrd):
        assert "step" in batch.schema.names, entity_path
        assert None not in batch.column("step").to_pylist(), entity_path


# ---------------------------------------------------------------------------- learning curves


def test_learning_curves_are_the_mean_over_seeds_per_step(tmp_path):
    def run(name, points):
        run_dir = tmp_path / "study" / name
        run_dir.mkdir(parents=True)
        lines = [json.dumps({"step": s, "epoch": 0, "results": {"val": {"mAP@0.25": v}, "unusual": {"mAP@0.25": v / 2}}})
                 for s, v in points]
        (run_dir / "eval.jsonl").write_text("\n".join(lines) + "\n")
        return run_dir

    runs = {"VoteNet": [run("procedural_votenet_s0", [(10, 0.1), (20, 0.3)]), run("procedural_votenet_s1", [(10, 0.2)])],
            "EON-VoteNet": [run("procedural_eon_votenet_s0", [(10, 0.4), (20, 0.6)])]}
    curves = write_learning_curves(tmp_path / "curves.rrd", runs)
    assert curves["VoteNet"]["val"] == [(10, pytest.approx(0.15), 2), (20, 0.3, 1)]
    rows = read_rrd(tmp_path / "curves.rrd")
    eon = [(r["step"], r["Scalars:scalars"][0]) for r in rows["/curves/unusual/EON-VoteNet"] if "step" in r]
    assert eon == [(10, pytest.approx(20.0)), (20, pytest.approx(30.0))]  # percent
    plots = [v for v in views(tmp_path / "curves.rrd") if v["kind"] == "TimeSeries"]
    assert [p["name"] for p in plots] == ["val mAP@0.25 (percent) vs training step",
                                          "unusual mAP@0.25 (percent) vs training step"]
    assert plots[0]["contents"] == ["+ /curves/val/VoteNet", "+ /curves/val/EON-VoteNet"]
    assert plots[0]["ScalarAxis:range"] == [0.0, 100.0]


# ---------------------------------------------------------------------------- a real screenshot


def test_the_viewer_renders_the_demo_to_a_picture_that_is_not_blank(demo_rrd, tmp_path):
    from dashboards.screenshot import colourful_fraction, missing_renderer, render

    reason = missing_renderer()
    if reason:
        pytest.skip(f"the rerun viewer cannot render here: {reason}")
    png = render(demo_rrd, tmp_path / "demo.png", size=(800, 450))
    assert 5_000 < png.stat().st_size < 300_000
    from PIL import Image

    assert Image.open(png).size == (800, 450)
    # the two 3D views (below the title bar, above the legend) show coloured predicted boxes
    for left, right in ((0.0, 0.5), (0.5, 1.0)):
        assert colourful_fraction(png, (left, 0.1, right, 0.85)) > 0.0005
    assert colourful_fraction(png, (0.0, 0.9, 1.0, 1.0)) < 0.01  # the legend: text, no boxes
