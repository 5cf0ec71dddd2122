"""Live monitoring end to end: the probe-scene hook, and a 2-rank torchrun training watched by a
monitor process whose .rrd recording is read back.

Network use is 127.0.0.1 only, on free ports; every subprocess has a timeout.
"""

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
import rerun  # noqa: F401  mandatory dependencies (pyproject.toml): a broken install fails, it is not skipped
import torch
import zenoh  # noqa: F401
from tensordict import TensorDict
from torch import nn

from detectors.tiny import TINY_OVERRIDES
from test_monitor import free_endpoint, read_rrd, texts

from eon.experiment import load_experiment
from eon.pipeline import ProbeScene, eval_datasets, train
from eon.telemetry import TelemetryConfig
from eon.telemetry.payload import flatten_eval
from eon.train.checkpoint import load_checkpoint
from eon.train.distributed import torchrun_command

REPO = Path(__file__).resolve().parents[2]
CONFIG = "configs/procedural_eon_votenet.yaml"
# 8 train scenes, batch 2: 4 steps on one rank, 2 per rank on two; 1024 points keeps steps short
TINY = [*TINY_OVERRIDES, "data.num_points=1024", "train.epochs=1", "train.batch_size=2", "train.log_every=1"]
CLASSES = ["chair", "table", "sofa"]


class FakeTelemetry:
    """Records every publish call (the trainer-facing surface of eon.telemetry.Telemetry)."""

    def __init__(self, probe_every: int, enabled: bool = True):
        self.config = TelemetryConfig(run="fake", probe_every=probe_every)
        self.enabled = enabled
        self.calls: list[tuple[str, tuple]] = []

    def __getattr__(self, name):
        if not name.startswith(("publish_", "update_status")):
            raise AttributeError(name)
        return lambda *args, **kwargs: self.calls.append((name, args))

    def boxes(self):
        return [args for name, args in self.calls if name == "publish_boxes"]


class StubDetector(nn.Module):
    """Writes fixed detections (two masked out, one below the 0.3 threshold); records its mode."""

    def __init__(self):
        super().__init__()
        self.bn = nn.BatchNorm1d(1)
        self.seen: list[tuple[bool, bool]] = []  # (training, grad enabled) per call

    def forward(self, td):
        self.seen.append((self.training, torch.is_grad_enabled()))
        b = td.batch_size[0]
        boxes = torch.arange(4 * 7, dtype=torch.float32).reshape(1, 4, 7).expand(b, 4, 7) + 1.0
        td.set(("detection", "boxes"), boxes)
        td.set(("detection", "scores"), torch.tensor([[0.9, 0.2, 0.8, 0.95]]).expand(b, 4))
        td.set(("detection", "labels"), torch.tensor([[2, 1, 0, 1]]).expand(b, 4))
        td.set(("detection", "mask"), torch.tensor([[True, True, True, False]]).expand(b, 4))
        return td


def one_scene() -> TensorDict:
    g = torch.Generator().manual_seed(0)
    return TensorDict({
        "points": torch.randn(64, 3, generator=g),
        "point_features": torch.zeros(64, 0),
        "instance": torch.full((64,), -1, dtype=torch.long),
        "gt": {"boxes": torch.tensor([[0.0, 1.0, 0.5, 1.0, 0.5, 0.8, 0.3]]), "labels": torch.tensor([2]),
               "symmetry": torch.tensor([0])},
        "scene_index": torch.tensor(0),
    }, batch_size=[])


class Holder:
    """What the hook reads from the trainer."""

    def __init__(self, model):
        self.model, self.device = model, torch.device("cpu")


def test_probe_scene_hook_filters_detections_and_restores_the_mode():
    telemetry, model, scene = FakeTelemetry(probe_every=3), StubDetector().train(), one_scene()
    probe = ProbeScene(telemetry, [scene], max_objects=4, class_names=CLASSES)
    for step in range(1, 8):
        probe(Holder(model), step)
    published = telemetry.boxes()
    assert [args[0] for args in published] == [1, 3, 6]  # step 1, then every probe_every
    assert model.training and model.seen == [(False, False)] * 3  # eval + no grad, then back
    step, points, gt_boxes, gt_labels, boxes, labels, scores, names = published[0]
    assert torch.equal(points, scene["points"]) and torch.equal(gt_boxes, scene["gt", "boxes"])
    assert gt_labels.tolist() == [2] and names == CLASSES
    assert scores.tolist() == pytest.approx([0.9, 0.8]) and labels.tolist() == [2, 0]  # mask and > 0.3
    assert torch.equal(boxes, torch.arange(28.0).reshape(4, 7)[[0, 2]] + 1.0)

    off = FakeTelemetry(probe_every=1, enabled=False)  # e.g. zenoh could not open
    ProbeScene(off, [scene], 4, CLASSES)(Holder(model), 1)
    assert off.calls == [] and len(model.seen) == 3


def test_a_failing_probe_warns_once_and_never_raises():
    class Broken(StubDetector):
        def forward(self, td):
            super().forward(td)
            raise RuntimeError("out of memory")

    model = Broken().train()
    probe = ProbeScene(FakeTelemetry(probe_every=1), [one_scene()], 4, CLASSES)
    with pytest.warns(UserWarning, match="probe scene failed at step 1 .*out of memory") as caught:
        for step in (1, 2, 3):
            probe(Holder(model), step)
    assert len(caught) == 1 and model.training  # restored despite the failure


def test_eval_results_per_split_are_flattened_for_the_wire():
    results = {"val": {"mAP@0.25": 0.4, "AP@0.25": {"chair": 0.6, "bed": None}}, "lr": 1e-3}
    assert flatten_eval(results) == {"val/mAP@0.25": 0.4, "val/AP@0.25": {"chair": 0.6, "bed": None}, "lr": 1e-3}
    with pytest.raises(ValueError, match="must be a dict"):
        flatten_eval([0.4])


def test_probing_during_training_publishes_and_leaves_the_run_unchanged(tmp_path):
    config = load_experiment(CONFIG, TINY)
    telemetry = FakeTelemetry(probe_every=2)
    torch.manual_seed(0)  # train() does not seed the model's initialisation
    train(config, tmp_path / "probed", max_steps=3, telemetry=telemetry)
    torch.manual_seed(0)
    train(config, tmp_path / "plain", max_steps=3)

    published = telemetry.boxes()
    assert [args[0] for args in published] == [1, 2]
    probe_scene = next(iter(eval_datasets(config).values()))[0]
    for step, points, gt_boxes, gt_labels, boxes, labels, scores, names in published:
        assert torch.equal(points, probe_scene["points"]) and torch.equal(gt_boxes, probe_scene["gt", "boxes"])
        assert torch.equal(gt_labels, probe_scene["gt", "labels"]) and len(names) == 10
        assert boxes.shape == (len(scores), 7) and bool((scores > 0.3).all())
    metrics = [args for name, args in telemetry.calls if name == "publish_metrics"]
    assert [m[0] for m in metrics] == [1, 2, 3]
    assert "loss/total" in metrics[0][2] and "rank" not in metrics[0][2]  # rank is in the key

    volatile = ("scenes_per_s", "memory_mb")
    rows = {run: [{k: v for k, v in json.loads(line).items() if k not in volatile}
                  for line in (tmp_path / run / "metrics.jsonl").read_text().splitlines()]
            for run in ("probed", "plain")}
    assert rows["probed"] == rows["plain"]
    probed, plain = (load_checkpoint(tmp_path / run / "checkpoints" / "last.pt")["model"]
                     for run in ("probed", "plain"))
    assert all(torch.equal(probed[k], plain[k]) for k in plain)  # the probe changes nothing, bitwise


# ---------------------------------------------------------------------------- processes


def subprocess_env() -> dict:
    return {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


def train_argv(run: str, endpoint: str, out: Path, *extra: str) -> list[str]:
    """``eon train`` arguments for the tiny config with telemetry to ``endpoint``."""
    return ["train", CONFIG, *TINY, "telemetry.enabled=true", f"telemetry.run={run}",
            f"telemetry.connect=[{endpoint}]", "--out", str(out), *extra]


def unique_run(tag: str) -> str:
    return f"{tag}-{os.getpid()}-{uuid.uuid4().hex[:8]}"


def start_monitor(endpoint: str, rrd: Path, log: Path, duration: float = 120.0) -> subprocess.Popen:
    """``eon monitor`` in a subprocess; returns once it listens (its log says so)."""
    cmd = [sys.executable, "-m", "eon.cli", "monitor", "--listen", endpoint, "--save", str(rrd),
           "--viewer", "none", "--duration", str(duration)]
    proc = subprocess.Popen(cmd, cwd=REPO, env=subprocess_env(), stdout=subprocess.DEVNULL,
                            stderr=open(log, "w"))
    deadline = time.monotonic() + 30
    while "monitor listening on" not in log.read_text():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"the monitor did not start: {log.read_text()[-2000:]}")
        time.sleep(0.05)
    return proc


def stop_monitor(proc: subprocess.Popen, log: Path) -> None:
    """SIGTERM (the monitor flushes its recording and exits 0), bounded."""
    proc.send_signal(signal.SIGTERM)
    try:
        assert proc.wait(30) == 0, log.read_text()[-2000:]
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.slow
def test_two_rank_torchrun_training_is_recorded_by_a_live_monitor(tmp_path):
    endpoint, run = free_endpoint(), unique_run("e2e")
    rrd, log = tmp_path / "run.rrd", tmp_path / "monitor.log"
    monitor = start_monitor(endpoint, rrd, log)
    try:
        argv = train_argv(run, endpoint, tmp_path / "run", "telemetry.probe_every=1")
        proc = subprocess.run(torchrun_command(2, argv), cwd=REPO, env=subprocess_env(), capture_output=True,
                              text=True, timeout=150)
        assert proc.returncode == 0, proc.stderr[-4000:]
        time.sleep(1.0)  # let the last messages and the leave events arrive
    finally:
        stop_monitor(monitor, log)
    assert "0 skipped as malformed" in log.read_text()

    rows = read_rrd(rrd)
    config = load_experiment(CONFIG, TINY)
    scene = next(iter(eval_datasets(config).values()))[0]
    workers = texts(rows, "/workers")
    for rank in (0, 1):
        assert sorted(r["step"] for r in rows[f"/metrics/{run}/{rank}/loss/total"]) == [1, 2]
        assert f"/metrics/{run}/{rank}/rank" not in rows
        gt = rows[f"/scene/{run}/{rank}/gt"]
        assert sorted(r["step"] for r in gt) == [1, 2]  # probe_every=1: a probe scene per step
        np.testing.assert_allclose(gt[0]["Boxes3D:centers"], scene["gt", "boxes"][:, :3].numpy(), rtol=1e-6)
        assert gt[0]["Boxes3D:class_ids"] == scene["gt", "labels"].tolist()
        assert len(rows[f"/scene/{run}/{rank}/points"][0]["Points3D:positions"]) == 1024
        assert f"/scene/{run}/{rank}/pred" in rows
        assert f"{run} rank {rank} joined" in workers
        assert any(t.startswith(f"{run} rank {rank} left") for t in workers)
    assert f"/config/{run}/0" in rows
    # rank 0 evaluated at the end of the epoch: per-split results, flattened (rerun escapes "@")
    assert rows[rf"/eval/{run}/0/val/mAP\@0.25"] and rows[rf"/eval/{run}/0/unusual/mAP\@0.25"]
