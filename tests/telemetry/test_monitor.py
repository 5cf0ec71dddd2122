"""Publisher + monitor in one process on a free loopback port; the .rrd is read back.

Every network use here is 127.0.0.1 only, bounded in count, and each wait has a deadline.
"""

import logging
import socket
import threading
import time

import numpy as np
import pytest
import rerun  # noqa: F401  mandatory dependencies (pyproject.toml): a broken install fails, it is not skipped
import zenoh  # noqa: F401
from rerun.chunk import RrdReader

from eon.telemetry import Telemetry, TelemetryConfig
from services.monitor import Monitor, main, parse_key

CLASSES = ["chair", "table", "sofa"]


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def pump(monitor: Monitor, until, timeout: float = 10.0) -> None:
    """Process messages until ``until()`` holds (fails after ``timeout`` s)."""
    deadline = time.monotonic() + timeout
    while not until():
        assert time.monotonic() < deadline, "monitor did not get the expected messages in time"
        monitor.process(timeout=0.02)


def read_rrd(path) -> dict[str, list[dict]]:
    """entity path -> list of rows {column: value} (timelines and components, no log_time)."""
    rows: dict[str, list[dict]] = {}
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        names = [n for n in batch.schema.names if n not in ("log_time", "rerun.controls.RowId")]
        cols = {n: batch.column(n).to_pylist() for n in names if n != "wall_time"}
        for i in range(batch.num_rows):
            rows.setdefault(chunk.entity_path, []).append({n: c[i] for n, c in cols.items()})
    return rows


def texts(rows, entity):
    return [t for row in rows.get(entity, []) for t in (row.get("TextLog:text") or [])]


def test_monitor_records_metrics_boxes_eval_and_workers(tmp_path):
    ep, rrd = free_endpoint(), tmp_path / "run.rrd"
    monitor = Monitor(listen=[ep], save_path=rrd)
    monitor.start()
    ranks = [Telemetry(TelemetryConfig(run="t1", connect=[ep]), rank=r, world_size=2) for r in (0, 1)]
    try:
        pump(monitor, lambda: all(monitor.streams.get(("t1", r), {}).get("alive") for r in (0, 1)))
        for step in range(5):
            for r, tel in enumerate(ranks):
                tel.publish_metrics(step, 0, {"loss": 10.0 - step - r, "samples_per_s": 50.0})
        rng = np.random.default_rng(0)
        gt = np.array([[1.0, 2.0, 0.5, 0.6, 0.5, 0.9, 0.3], [-1, 0, 0.4, 1.5, 0.8, 0.8, -2.0]])
        pred = gt[:1] + 0.05
        ranks[0].publish_boxes(4, rng.normal(size=(100, 3)), gt, [0, 2], pred, [0], [0.9], CLASSES)
        results = {"mAP@0.25": 0.5, "AP@0.25": {"chair": 0.75, "table": None, "sofa": 0.25}}
        ranks[0].publish_eval(4, results)
        ranks[1].update_status(step=4, epoch=0, checkpoint="/tmp/ckpt_4.pt")
        # A foreign, malformed message on the same keys: logged and skipped.
        raw = ranks[0]._session
        raw.put("eon/t1/0/metrics", b"{not json")
        raw.put("eon/t1/0/boxes", b"EON1garbage")
        pump(monitor, lambda: monitor.handled >= 2 + 10 + 1 + 1 + 1 and monitor.malformed >= 2)
        while monitor.process(timeout=0.3):  # the status replies count as handled too: drain
            pass
    finally:
        for tel in ranks:
            tel.close()
    pump(monitor, lambda: not any(s["alive"] for s in monitor.streams.values()))
    monitor.close()
    assert monitor.dropped == 0 and all(tel.dropped == 0 for tel in ranks)

    rows = read_rrd(rrd)
    loss0 = sorted((r["step"], r["Scalars:scalars"][0]) for r in rows["/metrics/t1/0/loss"])
    assert loss0 == [(s, 10.0 - s) for s in range(5)]
    assert len(rows["/metrics/t1/1/samples_per_s"]) == 5
    (gt_row,) = rows["/scene/t1/0/gt"]
    assert gt_row["step"] == 4 and gt_row["Boxes3D:class_ids"] == [0, 2]
    np.testing.assert_allclose(gt_row["Boxes3D:centers"], gt[:, :3], rtol=1e-6)
    np.testing.assert_allclose(gt_row["Boxes3D:half_sizes"], gt[:, 3:6] / 2, rtol=1e-6)
    angles = [r["angle"] for r in gt_row["Boxes3D:rotation_axis_angles"]]
    np.testing.assert_allclose(angles, gt[:, 6], rtol=1e-6)
    (pred_row,) = rows["/scene/t1/0/pred"]
    assert pred_row["Boxes3D:labels"] == ["chair 0.90"]
    assert len(rows["/scene/t1/0/points"][0]["Points3D:positions"]) == 100
    # rerun escapes "@" in entity paths
    assert rows[r"/eval/t1/0/AP\@0.25/chair"][0]["Scalars:scalars"] == [0.75]
    assert r"/eval/t1/0/AP\@0.25/table" not in rows  # undefined AP: no point
    assert "/config/t1/0" not in rows  # no config published: the queryable stays silent
    table = rows["/eval/t1/0/table"][0]["TextDocument:text"][0]
    assert "| chair | 0.750 |" in table and "| table | - |" in table and "| **mAP** | 0.500 |" in table
    workers = texts(rows, "/workers")
    for r in (0, 1):
        assert f"t1 rank {r} joined" in workers
        assert any(t.startswith(f"t1 rank {r} left") for t in workers)
    assert any("/tmp/ckpt_4.pt" in t for t in workers)
    skipped = texts(rows, "/monitor/log")
    assert len(skipped) == 2 and all("eon/t1/0/" in t for t in skipped)
    # every event is on the step timeline, the workers' and the monitor's own lines too
    for chunk in RrdReader(str(rrd)).stream():
        if not chunk.is_static:
            assert None not in chunk.to_record_batch().column("step").to_pylist(), chunk.entity_path
    at = {t: row["step"] for row in rows["/workers"] for t in row["TextLog:text"]}
    assert at["t1 rank 0 joined"] == 0 and at["t1 rank 1 checkpoint /tmp/ckpt_4.pt (step 4)"] == 4
    assert at["t1 rank 0 left (last step 4)"] == 4
    assert RrdReader(str(rrd)).blueprints(), "the dashboard blueprint is in the recording"


def test_late_monitor_finds_a_running_rank_via_main(tmp_path):
    """A rank that started first is found by liveliness history and answers its status query."""
    ep, rrd = free_endpoint(), tmp_path / "late.rrd"
    tel = Telemetry(TelemetryConfig(run="early", connect=[ep]), rank=3, world_size=4)
    try:
        assert tel.enabled
        tel.publish_config({"lr": 0.001, "epochs": 2, "out": tmp_path})  # a Path: as text
        tel.update_status(step=7, epoch=1, checkpoint="ck7.pt", metrics={"loss": 0.5})
        tel.publish_metrics(7, 1, {"loss": 0.5})  # sent with nobody listening: lost
        argv = ["--listen", ep, "--save", str(rrd), "--run", "early", "--duration", "2.5"]
        assert main(argv) == 0
    finally:
        tel.close()
    rows = read_rrd(rrd)
    assert "early rank 3 joined" in texts(rows, "/workers")
    assert any("ck7.pt (step 7)" in t for t in texts(rows, "/workers"))
    config = rows["/config/early/3"][0]["TextDocument:text"][0]
    assert '"lr": 0.001' in config and f'"out": "{tmp_path}"' in config


def test_run_filter_ignores_other_runs(tmp_path):
    ep = free_endpoint()
    monitor = Monitor(listen=[ep], run="mine", save_path=tmp_path / "f.rrd")
    monitor.start()
    tels = [Telemetry(TelemetryConfig(run=run, connect=[ep])) for run in ("mine", "other")]
    try:
        pump(monitor, lambda: ("mine", 0) in monitor.streams)
        for tel in tels:
            tel.publish_metrics(1, 0, {"loss": 1.0})
        pump(monitor, lambda: "loss" in monitor.metric_names)
        for _ in range(10):
            monitor.process(timeout=0.02)
    finally:
        for tel in tels:
            tel.close()
        monitor.close()
    assert set(monitor.streams) == {("mine", 0)}


def test_telemetry_without_any_peer_returns_immediately():
    tel = Telemetry(TelemetryConfig(run="alone", connect=[free_endpoint()], queue_size=4))
    try:
        assert tel.enabled
        t0 = time.perf_counter()
        points = np.zeros((50_000, 3), dtype=np.float32)
        for step in range(200):
            tel.publish_metrics(step, 0, {"loss": 1.0})
            tel.update_status(step=step)
        tel.publish_boxes(0, points, np.zeros((0, 7)), [], np.zeros((0, 7)), [], [], CLASSES)
        elapsed = time.perf_counter() - t0
        assert elapsed < 2.0, f"401 publish calls took {elapsed:.2f}s with no peer"
        assert tel.dropped > 0  # a 4-slot queue overflowed: dropped, not blocked
    finally:
        tel.close()
    assert not tel.enabled


def test_publisher_never_raises(caplog):
    tel = Telemetry(TelemetryConfig(run="crash", connect=[free_endpoint()]))
    assert tel.enabled
    tel._session.close()  # zenoh closed underneath the trainer
    with caplog.at_level(logging.WARNING, logger="eon.telemetry.publisher"):
        for step in range(3):
            tel.publish_metrics(step, 0, {"loss": 1.0})
        tel.publish_eval(0, {"mAP@0.25": 0.1})
        tel.publish_config({"x": 1})
        tel.update_status(step=3, checkpoint="c.pt")
        tel.publish_boxes(0, np.zeros((4, 2)), [], [], [], [], [], CLASSES)  # bad shape
        tel.publish_metrics(-1, 0, {"loss": "nan?"})  # bad input
        tel.close()
        tel.close()
    assert tel.dropped == 8
    assert any("send of" in r.message for r in caplog.records)
    assert any("boxes rejected" in r.message and "points has shape" in r.message for r in caplog.records)
    assert status_is_kept(tel)


def status_is_kept(tel) -> bool:
    status = tel.status()
    return status["step"] == 3 and status["checkpoint"] == "c.pt"


def test_disabled_or_unopenable_telemetry_is_a_noop(caplog):
    off = Telemetry(TelemetryConfig(enabled=False))
    off.publish_metrics(0, 0, {"loss": 1.0})
    off.close()
    assert not off.enabled and off.dropped == 0
    with socket.socket() as busy:  # a port already taken: zenoh cannot listen there
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        ep = f"tcp/127.0.0.1:{busy.getsockname()[1]}"
        with caplog.at_level(logging.WARNING, logger="eon.telemetry.publisher"):
            tel = Telemetry(TelemetryConfig(run="x", listen=[ep]))
            tel.publish_metrics(0, 0, {"loss": 1.0})
            tel.close()
    assert not tel.enabled
    assert [r.message for r in caplog.records if "cannot open zenoh" in r.message]
    # and the monitor reports the same problem as a clear error
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        ep = f"tcp/127.0.0.1:{busy.getsockname()[1]}"
        with pytest.raises(RuntimeError, match="monitor cannot open zenoh"):
            Monitor(listen=[ep], save_path="unused.rrd").start()


def test_monitor_argument_errors(tmp_path):
    with pytest.raises(ValueError, match="nowhere to write"):
        Monitor(viewer="none")
    with pytest.raises(ValueError, match="viewer must be"):
        Monitor(viewer="firefox")
    with pytest.raises(ValueError, match="run name"):
        Monitor(run="a/*", save_path=tmp_path / "x.rrd")
    with pytest.raises(ValueError, match="bad endpoint"):
        Monitor(listen=["localhost"], save_path=tmp_path / "x.rrd")
    assert main(["--viewer", "bogus"]) == 2
    assert parse_key("eon/r-1/12/metrics") == ("r-1", 12, "metrics")
    for key in ("eon/r/x/metrics", "eon/r/0/weights", "foo/r/0/metrics", "eon/r/0"):
        with pytest.raises(ValueError):
            parse_key(key)


def test_monitor_stop_from_another_thread(tmp_path):
    monitor = Monitor(listen=[free_endpoint()], save_path=tmp_path / "s.rrd")
    thread = threading.Thread(target=monitor.run, kwargs={"duration": 30})
    thread.start()
    time.sleep(0.3)
    monitor.stop()
    thread.join(10)
    assert not thread.is_alive()


def test_rank_reconnects_to_a_restarted_monitor(tmp_path):
    ep = free_endpoint()
    tel = Telemetry(TelemetryConfig(run="again", connect=[ep]))
    try:
        for i in range(2):
            monitor = Monitor(listen=[ep], save_path=tmp_path / f"m{i}.rrd")
            monitor.start()
            pump(monitor, lambda: monitor.streams.get(("again", 0), {}).get("alive"))
            tel.publish_metrics(i, 0, {"loss": float(i)})
            pump(monitor, lambda: "loss" in monitor.metric_names)
            monitor.close()
    finally:
        tel.close()
    assert tel.dropped == 0
