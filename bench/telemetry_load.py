"""Telemetry load benchmark (not a test): what the monitor sustains on loopback.

The monitor runs in a child process (writing an .rrd to a temporary directory); this process
plays ``--ranks`` training ranks, each a :class:`eon.telemetry.Telemetry`, publishing metrics
messages (``--metrics`` scalars each) at increasing offered rates, plus one probe scene
(``--points`` points, 20 boxes) per rank every ``--probe-every`` messages. For every rate it
prints the messages sent (metrics + probes), what the publishers dropped (their queue full),
what the monitor handled (written to rerun) and what was lost in between (zenoh congestion
control DROP, or the monitor's ring buffers overwriting the oldest when it falls behind), the
monitor's rate while under load, and its resident memory (RSS), sampled every 0.2 s.

    .venv/bin/python bench/telemetry_load.py --rates 500 2000 8000 0 --phase 3

A rate of 0 means "as fast as possible".
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import socket
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from eon.telemetry import Telemetry, TelemetryConfig  # noqa: E402


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def monitor_child(endpoint: str, rrd: str, queue_size: int, conn) -> None:
    """Run a Monitor; answer each "stats" request with its counters; stop on "stop"."""
    from services.monitor import Monitor

    monitor = Monitor(listen=[endpoint], save_path=rrd, queue_size=queue_size)
    monitor.start()
    conn.send("ready")
    while True:
        if conn.poll():
            cmd = conn.recv()
            if cmd == "stop":
                break
            conn.send((monitor.handled, monitor.malformed))
        monitor.process(timeout=0.01)
    monitor.close()
    conn.send("closed")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rates", type=float, nargs="+", default=[500, 2000, 8000, 0],
                   help="offered metrics messages/s, all ranks together (0: flat out)")
    p.add_argument("--phase", type=float, default=3.0, help="seconds per rate")
    p.add_argument("--ranks", type=int, default=2)
    p.add_argument("--metrics", type=int, default=4, help="scalars per metrics message")
    p.add_argument("--points", type=int, default=20000, help="points per probe scene")
    p.add_argument("--probe-every", type=int, default=500, help="metrics messages per probe")
    p.add_argument("--queue-size", type=int, default=1000, help="monitor ring size per kind")
    args = p.parse_args(argv)  # fmt: skip

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    tmp = tempfile.mkdtemp(prefix="eon-telemetry-bench-")
    rrd = os.path.join(tmp, "bench.rrd")
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=monitor_child, args=(endpoint, rrd, args.queue_size, child))
    proc.start()
    assert parent.recv() == "ready"
    print(f"monitor pid {proc.pid}, RSS at start {rss_mb(proc.pid):.0f} MB; {endpoint}")

    config = TelemetryConfig(run="bench", connect=[endpoint], queue_size=100_000)
    ranks = [Telemetry(config, rank=r, world_size=args.ranks) for r in range(args.ranks)]
    time.sleep(1.0)  # let the ranks connect
    rng = np.random.default_rng(0)
    points = rng.normal(size=(args.points, 3)).astype(np.float32)
    boxes = np.concatenate([rng.normal(size=(20, 3)), np.ones((20, 3)), np.zeros((20, 1))], 1)
    labels, names = np.zeros(20, dtype=np.int64), ["chair"]

    def stats():
        parent.send("stats")
        return np.array(parent.recv())

    header = (f"{'offered/s':>10} {'sent':>8} {'pub drop':>8} {'handled':>8} {'lost':>8} "
              f"{'handled/s':>9} {'RSS MB':>7} {'RSS max':>7}")  # fmt: skip
    print(header)
    step = 0
    for rate in args.rates:
        before, pub_before = stats(), sum(t.dropped for t in ranks)
        sent, probes, t0, next_rss, rss_max = 0, 0, time.perf_counter(), 0.0, 0.0
        while (now := time.perf_counter()) - t0 < args.phase:
            if rate > 0 and sent >= rate * (now - t0):
                time.sleep(0.0005)
                continue
            tel = ranks[sent % args.ranks]
            tel.publish_metrics(step, 0, {f"m{i}": float(step + i) for i in range(args.metrics)})
            if sent % args.probe_every == 0:
                tel.publish_boxes(step, points, boxes, labels, boxes, labels, labels + 0.5, names)
                probes += 1
            sent, step = sent + 1, step + 1
            if now >= next_rss:
                rss_max, next_rss = max(rss_max, rss_mb(proc.pid)), now + 0.2
        elapsed = time.perf_counter() - t0
        during = stats() - before  # handled while under load: the sustained rate
        time.sleep(1.0)  # drain
        handled, malformed = stats() - before
        assert malformed == 0
        pub_drop = sum(t.dropped for t in ranks) - pub_before
        lost = sent + probes - pub_drop - handled
        rss = rss_mb(proc.pid)
        offered = f"{sent / elapsed:.0f}" + ("*" if rate == 0 else "")
        print(f"{offered:>10} {sent + probes:>8} {pub_drop:>8} {handled:>8} {lost:>8} "
              f"{during[0] / elapsed:>9.0f} {rss:>7.0f} {max(rss, rss_max):>7.0f}")  # fmt: skip
    for tel in ranks:
        tel.close()
    parent.send("stop")
    parent.recv()
    proc.join(10)
    size = os.path.getsize(rrd) / 1e6
    print(f"(* flat out) recording {size:.1f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
