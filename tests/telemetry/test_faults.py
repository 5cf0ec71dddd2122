"""Telemetry faults: a monitor killed mid-run, no subscriber at all, malformed messages.

(The elastic restart of a killed rank is tested in tests/train/test_train_distributed.py.)
Network use is 127.0.0.1 only, on free ports; every subprocess and wait has a deadline.
"""

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import rerun  # noqa: F401  mandatory dependencies (pyproject.toml): a broken install fails, it is not skipped
import zenoh  # noqa: F401

from test_end_to_end import CONFIG, REPO, TINY, start_monitor, subprocess_env, train_argv, unique_run
from test_monitor import free_endpoint, pump, read_rrd, texts

from eon.experiment import load_experiment
from eon.pipeline import train
from eon.telemetry import Telemetry, TelemetryConfig, open_telemetry
from eon.telemetry.config import zenoh_config
from eon.telemetry.payload import encode_arrays
from services.monitor import Monitor

BLOCKED_SEND_S = 1.0  # a step that waits on a dead peer takes at least this much longer
STEPS = 12  # one rank, batch 1 (12 train scenes): the monitor is killed after step 4


@pytest.mark.slow
def test_killing_the_monitor_neither_stops_nor_slows_training(tmp_path):
    endpoint, run = free_endpoint(), unique_run("kill")
    out, log = tmp_path / "run", tmp_path / "monitor.log"
    monitor = start_monitor(endpoint, tmp_path / "run.rrd", log)
    argv = train_argv(run, endpoint, out, "telemetry.probe_every=1", "train.batch_size=1",
                      "data.procedural.num_train_scenes=12", f"--max-steps={STEPS}")
    trainer = subprocess.Popen([sys.executable, "-m", "eon.cli", *argv], cwd=REPO, env=subprocess_env(),
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        metrics = out / "metrics.jsonl"
        deadline = time.monotonic() + 90
        while not (metrics.exists() and len(metrics.read_text().splitlines()) >= 4):
            assert trainer.poll() is None and time.monotonic() < deadline, "training did not get to step 4"
            time.sleep(0.05)
        monitor.send_signal(signal.SIGKILL)  # no flush, no goodbye: the peer just vanishes
        monitor.wait(10)
        killed_after = len(metrics.read_text().splitlines())
        _, err = trainer.communicate(timeout=90)
    finally:
        for proc in (trainer, monitor):
            if proc.poll() is None:
                proc.kill()
    assert trainer.returncode == 0, err[-4000:]
    rows = [json.loads(line) for line in metrics.read_text().splitlines()]
    assert [r["step"] for r in rows] == list(range(1, STEPS + 1))
    # one scene per step: the step time (probe included) is 1 / scenes_per_s; step 1 warms up
    step_s = {r["step"]: 1.0 / r["scenes_per_s"] for r in rows}
    before = np.median([step_s[s] for s in range(2, killed_after + 1)])
    after = np.median([step_s[s] for s in range(killed_after + 1, STEPS + 1)])
    # A publisher that waits on the dead peer costs seconds a step (zenoh's lease is 10 s); the
    # host's own speed swings up to ~4x within minutes (steal time), so medians, and an absolute
    # allowance that a blocked send exceeds but a slow machine does not.
    assert after < 3 * before + BLOCKED_SEND_S, (
        f"steps took {after:.3f}s (median) after the monitor died vs {before:.3f}s before")
    assert "Traceback" not in err


def test_training_with_telemetry_and_no_subscriber_completes(tmp_path):
    overrides = [*TINY, "telemetry.enabled=true", f"telemetry.run={unique_run('alone')}",
                 f"telemetry.connect=[{free_endpoint()}]", "telemetry.probe_every=1"]
    config = load_experiment(CONFIG, overrides)
    telemetry = open_telemetry(config.telemetry)
    try:
        assert telemetry.enabled  # a session is open; it just has nobody to talk to
        summary = train(config, tmp_path / "run", max_steps=3, telemetry=telemetry)
    finally:
        telemetry.close()
    assert summary["step"] == 3
    assert telemetry.status()["step"] == 3 and telemetry.dropped == 0
    assert len((tmp_path / "run" / "metrics.jsonl").read_text().splitlines()) == 3


def test_monitor_skips_every_kind_of_malformed_message_and_goes_on(tmp_path):
    """A foreign peer writes junk on every key of the key space; valid messages still land."""
    ep, rrd = free_endpoint(), tmp_path / "junk.rrd"
    monitor = Monitor(listen=[ep], save_path=rrd)
    monitor.start()
    import zenoh

    tel = Telemetry(TelemetryConfig(run="j", connect=[ep]), rank=0, world_size=1)
    foreign = zenoh.open(zenoh_config([], [ep]))
    good_boxes = dict(points=np.zeros((5, 3), np.float32), gt_boxes=np.ones((1, 7), np.float32),
                      gt_labels=np.array([0]), pred_boxes=np.ones((1, 7), np.float32),
                      pred_labels=np.array([0]), pred_scores=np.array([0.5], np.float32))
    junk = [
        ("eon/j/0/metrics", b'{"step": 1, "epoch": 0, "metrics": {"loss": "high"}}'),  # not a number
        ("eon/j/0/metrics", b'{"step": -3, "epoch": 0, "metrics": {}}'),  # negative step
        ("eon/j/0/metrics", b"\xff\xfe not utf-8"),
        ("eon/j/0/eval", b'{"step": 1, "results": [0.5]}'),  # results not a dict
        ("eon/j/0/status", b'{"step": 1, "checkpoint": 7}'),  # checkpoint not a path
        ("eon/j/0/config", b'["not", "an", "object"]'),
        ("eon/j/0/boxes", encode_arrays({"step": 1, "class_names": ["chair"]},
                                        {**good_boxes, "gt_labels": np.array([5])})),  # unknown class
        ("eon/j/0/boxes", encode_arrays({"step": 1, "class_names": ["chair"]},
                                        {**good_boxes, "pred_boxes": np.full((1, 7), np.nan, np.float32)})),
        ("eon/j/0/boxes", encode_arrays({"step": 1, "class_names": ["chair"]},
                                        {k: v for k, v in good_boxes.items() if k != "points"})),
        ("eon/j/0/boxes", b""),
        ("eon/j/x/metrics", b'{"step": 1, "epoch": 0, "metrics": {"loss": 1.0}}'),  # rank not a number
        # issue 28 item 14: a step past int64 killed the monitor (OverflowError, raised again on the skip path)
        ("eon/j/0/metrics", b'{"step": 9223372036854775808, "epoch": 0, "metrics": {"loss": 1.0}}'),
        ("eon/j/0/status", b'{"step": 99999999999999999999999, "epoch": 0}'),
    ]
    try:
        pump(monitor, lambda: monitor.streams.get(("j", 0), {}).get("alive"))
        for step, (key, data) in enumerate(junk, 1):
            foreign.put(key, data)
            tel.publish_metrics(step, 0, {"loss": 1.0})  # interleaved valid messages
        tel.publish_boxes(3, good_boxes["points"], good_boxes["gt_boxes"], [0], good_boxes["pred_boxes"], [0],
                          [0.5], ["chair"])
        # handled: the join, the status reply, the valid metrics and the probe scene
        pump(monitor, lambda: monitor.malformed >= len(junk) and monitor.handled >= 2 + len(junk) + 1)
        while monitor.process(timeout=0.3):  # and anything still in flight
            pass
    finally:
        foreign.close()
        tel.close()
        monitor.close()
    assert monitor.malformed == len(junk)
    rows = read_rrd(rrd)
    assert sorted(r["step"] for r in rows["/metrics/j/0/loss"]) == list(range(1, len(junk) + 1))  # no junk
    assert rows["/scene/j/0/gt"][0]["step"] == 3
    skipped = texts(rows, "/monitor/log")
    assert len(skipped) == len(junk)
    for needle in ("not a number", "integer in [0, 2^53]", "unknown class", "NaN", "lacks arrays", "eon/j/x"):
        assert any(needle in text for text in skipped), (needle, skipped)


def test_a_flood_is_counted_as_dropped_and_an_oversized_payload_is_refused_unread(tmp_path):
    """The ring channels dropped ~90% of a flood while the monitor reported '0 dropped' (issue 28)."""
    ep = free_endpoint()
    monitor = Monitor(listen=[ep], save_path=tmp_path / "flood.rrd", queue_size=4)
    monitor.start()
    foreign = zenoh.open(zenoh_config([], [ep]))
    flood = 200
    try:
        time.sleep(0.5)  # the foreign session connects
        for step in range(1, flood + 1):
            foreign.put("eon/f/0/metrics", json.dumps({"step": step, "epoch": 0, "metrics": {"loss": 1.0}}).encode(),
                        congestion_control=zenoh.CongestionControl.BLOCK)  # losses are the monitor's, not the sender's
        foreign.put("eon/f/0/metrics", b'{"step": 1, "epoch": 0, "metrics": {"loss": "' + b"x" * (2 << 20) + b'"}}')
        deadline = time.monotonic() + 10
        while (monitor.dropped < flood - 4 or not monitor.oversized) and time.monotonic() < deadline:
            time.sleep(0.1)  # nothing processed yet: the inbox holds 4, the rest overflow
        assert monitor.dropped == flood - 4
        while monitor.process(timeout=0.3):
            pass
    finally:
        foreign.close()
        monitor.close()
    assert monitor.handled == 4 and monitor.malformed == 0 and monitor.oversized == 1
