"""The monitor service: follows training ranks over zenoh and writes what they send to rerun.

It subscribes to ``eon/**`` (or ``eon/<run>/**``) and to the ranks' liveliness tokens (with
history, so ranks started before the monitor show up), asks each rank that appears for its
status and config (queryables), and writes to a rerun recording: metric curves, eval tables,
the probe scene with GT and predicted boxes, and a log of workers joining and leaving, with the
blueprints of ``dashboards.blueprints``. A malformed message is logged and skipped.

Memory stays bounded: messages wait in one bounded inbox per kind (``queue_size`` each, 8 for
probe scenes, which are large), which drops the oldest when the monitor falls behind (a live
view wants the latest); joins, leaves and query replies go through one bounded queue. A payload
over its kind's size limit (`MAX_PAYLOAD_BYTES`) is refused unread. Every message lost either
way is counted (``dropped``, ``oversized``). Per-stream state is one status dict; the numbers of
streams and of metric names in the blueprint are capped.

Run it with ``eon monitor`` or ``python -m services.monitor``.
"""

from __future__ import annotations

import argparse
import collections
import logging
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence

from dashboards.viewer import viewer_executable
from eon.train.distributed import free_port
from eon.telemetry import payload
from eon.telemetry.config import DEFAULT_ENDPOINT, check_endpoints, check_run_name, zenoh_config

log = logging.getLogger(__name__)

MAX_METRIC_NAMES = 256  # beyond this, new names are still logged but get no plot of their own
MAX_STREAMS = 1024  # (run, rank) pairs followed at once; more are refused (memory bound)
BLUEPRINT_EVERY_S = 1.0  # re-send the blueprint at most this often
KINDS = ("config", "metrics", "eval", "boxes", "status")
MAX_PAYLOAD_BYTES = {"boxes": 16 << 20, "other": 1 << 20}  # a probe scene; a JSON message (metrics, ...)
APP_ID = "eon-monitor"  # the application id of its recordings (a blueprint file must name it too)


def parse_key(key: str) -> tuple[str, int, str]:
    """``eon/<run>/<rank>/<kind>`` -> ``(run, rank, kind)``; ``ValueError`` otherwise."""
    parts = str(key).split("/")
    if len(parts) != 4 or parts[0] != "eon" or not parts[2].isdigit():
        raise ValueError(f"{key}: not an eon/<run>/<rank>/<kind> key")
    if parts[3] not in KINDS + ("alive",):
        raise ValueError(f"{key}: unknown message kind {parts[3]!r}")
    return check_run_name(parts[1], key), int(parts[2]), parts[3]


def spawn_viewer(memory_limit: str = "2GB") -> tuple[subprocess.Popen, str]:
    """Start a rerun viewer bound to 127.0.0.1 in its own process group; returns (process, url)."""
    exe = viewer_executable()
    port = free_port()
    cmd = [exe, "--bind", "127.0.0.1", "--port", str(port), "--memory-limit", memory_limit]
    proc = subprocess.Popen(cmd, start_new_session=True)
    # Wait for its server to come up, then a moment more: a viewer without a display opens the
    # port and then exits, and a recording stream would wait on it for seconds.
    deadline, up_since = time.monotonic() + 15.0, None
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(
                f"the rerun viewer exited (code {proc.returncode}; no display?): "
                "use --save FILE.rrd or --viewer URL instead"
            )
        if up_since is None:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                up_since = time.monotonic()
            except OSError:
                pass
        elif time.monotonic() - up_since > 1.0:
            return proc, f"rerun+http://127.0.0.1:{port}/proxy"
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)
    raise RuntimeError("the rerun viewer did not start within 15 s")


class _Inbox:
    """A bounded FIFO of (kind, key, payload) filled on zenoh's threads: when full, the oldest
    message is dropped (a live view wants the latest) and counted in ``dropped``."""

    def __init__(self, size: int):
        self.size, self.dropped = size, 0
        self._items: collections.deque = collections.deque()
        self._lock = threading.Lock()

    def put(self, item) -> None:
        with self._lock:
            if len(self._items) >= self.size:
                self._items.popleft()
                self.dropped += 1
            self._items.append(item)

    def get(self):
        """The oldest message, or None."""
        with self._lock:
            return self._items.popleft() if self._items else None


class Monitor:
    """Subscribes to EON telemetry and writes it to rerun.

    Args:
        listen / connect: zenoh endpoints; both empty -> listen on :data:`DEFAULT_ENDPOINT`
            (where training ranks connect by default).
        run: follow only this run (None: every run).
        save_path: write the recording to this ``.rrd`` file.
        viewer: None / "none", "spawn" (a local viewer on 127.0.0.1), or a viewer gRPC URL.
        queue_size: messages of each kind buffered between zenoh and the rerun writer (a
            buffered sample can pin a zenoh receive batch, so keep this modest).
        query_timeout: seconds to wait for a rank's status/config replies.
    """

    def __init__(
        self,
        listen: Sequence[str] = (),
        connect: Sequence[str] = (),
        run: str | None = None,
        save_path: str | os.PathLike | None = None,
        viewer: str | None = None,
        queue_size: int = 1000,
        query_timeout: float = 2.0,
    ):
        self.listen = check_endpoints(list(listen), "listen")
        self.connect = check_endpoints(list(connect), "connect")
        if not self.listen and not self.connect:
            self.listen = [DEFAULT_ENDPOINT]
        self.run_filter = None if run is None else check_run_name(run, "monitor --run")
        if viewer in (None, "none", ""):
            viewer = None
        elif viewer != "spawn" and "://" not in viewer:
            raise ValueError(f"viewer must be 'spawn', 'none' or a URL, got {viewer!r}")
        if save_path is None and viewer is None:
            raise ValueError("monitor has nowhere to write: give save_path and/or a viewer")
        if not isinstance(queue_size, int) or queue_size < 1:
            raise ValueError(f"queue_size must be a positive integer, got {queue_size!r}")
        self.save_path, self.viewer, self.query_timeout = save_path, viewer, query_timeout
        self.queue_size = queue_size
        self._events: queue.Queue = queue.Queue(maxsize=1000)  # joins, leaves, query replies
        self._subs: list = []
        self._turn = 0
        self._stop = threading.Event()
        self._session = self._rec = self._viewer_proc = None
        self.handled = self.malformed = self.oversized = self._events_dropped = 0
        self._inboxes: list[_Inbox] = []
        self.streams: dict[tuple[str, int], dict] = {}  # (run, rank) -> {"alive", "status"}
        self.metric_names: set[str] = set()
        self.eval_names: set[str] = set()  # flat scalar eval results, e.g. "val/mAP@0.25"
        self.metric_max: dict[str, float] = {}  # largest value of each non-loss metric (axis tops)
        self._blueprint_dirty, self._blueprint_sent = True, 0.0

    # ------------------------------------------------------------ zenoh side

    @property
    def dropped(self) -> int:
        """Messages lost because the monitor fell behind (its queues were full)."""
        return self._events_dropped + sum(inbox.dropped for inbox in self._inboxes)

    def _push(self, kind: str, key: str, data: bytes | None) -> None:
        """Called on zenoh threads: enqueue, never block."""
        try:
            self._events.put_nowait((kind, key, data))
        except queue.Full:
            self._events_dropped += 1

    def _receiver(self, inbox: "_Inbox", limit: int):
        """A subscriber callback (zenoh's threads): the sample into ``inbox``, unless its payload
        is over ``limit`` bytes (then only counted, never copied)."""
        def receive(sample) -> None:
            if len(sample.payload) > limit:
                self.oversized += 1
            else:
                inbox.put(self._item(sample))
        return receive

    @staticmethod
    def _item(sample) -> tuple[str, str, bytes]:
        key = str(sample.key_expr)
        return key.rsplit("/", 1)[-1], key, sample.payload.to_bytes()

    def _on_liveliness(self, sample) -> None:
        import zenoh

        alive = sample.kind == zenoh.SampleKind.PUT
        self._push("join" if alive else "leave", str(sample.key_expr), None)

    def _on_reply(self, reply) -> None:
        sample = reply.ok
        if sample is not None:
            self._push(*self._item(sample))

    def _query(self, run: str, rank: int) -> None:
        for kind in ("status", "config"):
            self._session.get(f"eon/{run}/{rank}/{kind}", self._on_reply, timeout=self.query_timeout)

    def start(self) -> None:
        """Open the rerun sinks and the zenoh session, and subscribe."""
        import rerun as rr
        import zenoh

        from dashboards.blueprints import monitor_blueprint

        sinks = []
        if self.viewer == "spawn":
            self._viewer_proc, url = spawn_viewer()
            sinks.append(rr.GrpcSink(url))
        elif self.viewer is not None:
            sinks.append(rr.GrpcSink(self.viewer))
        if self.save_path is not None:
            sinks.append(rr.FileSink(os.fspath(self.save_path)))
        self._rec = rr.RecordingStream(APP_ID)
        self._rec.set_sinks(*sinks, default_blueprint=monitor_blueprint())

        prefix = f"eon/{self.run_filter or '*'}/*"
        try:
            self._session = zenoh.open(zenoh_config(self.listen, self.connect))
        except zenoh.ZError as err:
            self.close()
            raise RuntimeError(
                f"monitor cannot open zenoh (listen {self.listen}, connect {self.connect}): {err}"
            ) from err
        self._inboxes, self._subs = [], []
        for kind in ("boxes", "metrics", "eval", "status", "config"):
            inbox = _Inbox(8 if kind == "boxes" else self.queue_size)
            limit = MAX_PAYLOAD_BYTES["boxes" if kind == "boxes" else "other"]
            self._inboxes.append(inbox)
            self._subs.append(self._session.declare_subscriber(f"{prefix}/{kind}", self._receiver(inbox, limit)))
        self._liveliness = self._session.liveliness().declare_subscriber(
            f"{prefix}/alive", self._on_liveliness, history=True
        )
        log.info("monitor listening on %s, connecting to %s", self.listen, self.connect)

    # ------------------------------------------------------------ rerun side

    def _handle(self, kind: str, key: str, data: bytes | None) -> None:
        from dashboards import training
        from dashboards.blueprints import axis_top, is_loss
        from dashboards.scene import log_scene

        rec = self._rec
        self._set_time()
        run, rank, _ = parse_key(key)
        stream = self.streams.get((run, rank))
        if stream is None:
            if len(self.streams) >= MAX_STREAMS:
                raise ValueError(f"{key}: already following {MAX_STREAMS} (run, rank) streams")
            stream = self.streams[(run, rank)] = {"alive": False, "status": {}}
            self._blueprint_dirty = True
        # events that carry no step (joins, leaves) go on the step timeline at the stream's last step
        rec.set_time("step", sequence=stream["status"].get("step") or 0)
        if kind == "join":
            stream["alive"] = True
            training.log_worker_event(rec, f"{run} rank {rank} joined")
            self._query(run, rank)
        elif kind == "leave":
            stream["alive"] = False
            step = stream["status"].get("step")
            training.log_worker_event(rec, f"{run} rank {rank} left (last step {step})", "WARN")
        elif kind == "metrics":
            step, epoch, metrics = payload.parse_metrics(data, key)
            stream["status"].update(step=step, epoch=epoch)
            training.log_metrics(rec, run, rank, step, metrics)
            self._add_names(self.metric_names, metrics)
            for name, value in metrics.items():
                if name in self.metric_names and not is_loss(name):
                    grown = axis_top(value) > axis_top(self.metric_max.get(name, 0.0))
                    self.metric_max[name] = max(value, self.metric_max.get(name, value))
                    self._blueprint_dirty |= grown
        elif kind == "eval":
            step, results = payload.parse_eval(data, key)
            training.log_eval(rec, run, rank, step, results)
            self._add_names(self.eval_names, [n for n, v in results.items() if not isinstance(v, dict)])
        elif kind == "boxes":
            step, names, a = payload.parse_boxes(data, key)
            log_scene(
                rec, training.scene_entity(run, rank), a["points"], names,
                a["gt_boxes"], a["gt_labels"], a["pred_boxes"], a["pred_labels"],
                a["pred_scores"], step=step,
            )  # fmt: skip
        elif kind == "config":
            training.log_config(rec, run, rank, payload.parse_config(data, key))
        elif kind == "status":
            status = payload.parse_status(data, key)
            checkpoint = status.get("checkpoint")
            if isinstance(status.get("step"), int):
                rec.set_time("step", sequence=status["step"])
            if checkpoint and checkpoint != stream["status"].get("checkpoint"):
                msg = f"{run} rank {rank} checkpoint {checkpoint} (step {status.get('step')})"
                training.log_worker_event(rec, msg)
            stream["status"] = {k: status.get(k) for k in ("step", "epoch", "checkpoint")}
        else:
            raise ValueError(f"{key}: unknown message kind {kind!r}")

    def _set_time(self, step: int | None = None) -> None:
        self._rec.reset_time()
        self._rec.set_time("wall_time", timestamp=time.time())
        if step is not None:
            self._rec.set_time("step", sequence=step)

    def _add_names(self, names: set[str], new) -> None:
        """Add ``new`` names to ``names`` (a plot each), up to MAX_METRIC_NAMES."""
        new = set(new) - names
        if new and len(names) < MAX_METRIC_NAMES:
            names |= set(sorted(new)[: MAX_METRIC_NAMES - len(names)])
            self._blueprint_dirty = True

    def latest_step(self) -> int:
        """The highest step any stream has reached (0 before any)."""
        return max((s["status"].get("step") or 0 for s in self.streams.values()), default=0)

    def _send_blueprint(self, force: bool = False) -> None:
        from dashboards.blueprints import monitor_blueprint

        now = time.monotonic()
        if self._blueprint_dirty and (force or now - self._blueprint_sent >= BLUEPRINT_EVERY_S):
            blueprint = monitor_blueprint(self.metric_names, list(self.streams), self.eval_names, self.metric_max)
            self._rec.send_blueprint(blueprint)
            self._blueprint_dirty, self._blueprint_sent = False, now

    def _next(self, timeout: float):
        """Next message (events first, then the kinds in turn), or None after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                return self._events.get_nowait()
            except queue.Empty:
                pass
            for i in range(len(self._inboxes)):
                item = self._inboxes[(self._turn + i) % len(self._inboxes)].get()
                if item is not None:
                    self._turn += 1
                    return item
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.002)

    def process(self, timeout: float = 0.05) -> bool:
        """Handle one message if one arrives within ``timeout``; False if none did."""
        item = self._next(timeout)
        if item is not None:
            try:
                self._handle(*item)
                self.handled += 1
            except Exception as err:  # malformed message, or anything else: log, skip, go on
                self.malformed += 1
                if self.malformed <= 20:
                    log.warning("skipped message: %s", str(err)[:500])
                try:  # the skip path itself must never take the monitor down
                    from dashboards.training import log_monitor_warning

                    self._set_time(self.latest_step())
                    log_monitor_warning(self._rec, f"skipped {item[1]}: {str(err)[:500]}")
                except Exception as again:  # noqa: BLE001
                    log.warning("could not record the skipped message: %s", str(again)[:200])
        self._send_blueprint()
        return item is not None

    def run(self, duration: float | None = None) -> None:
        """Start (if needed) and process messages until ``duration`` s pass or :meth:`stop`."""
        if self._session is None:
            self.start()
        deadline = None if duration is None else time.monotonic() + duration
        try:
            while not self._stop.is_set() and (deadline is None or time.monotonic() < deadline):
                self.process()
        finally:
            self.close()

    def stop(self) -> None:
        """Ask :meth:`run` to return (thread- and signal-safe)."""
        self._stop.set()

    def close(self) -> None:
        """Leave zenoh, flush the recording, stop a spawned viewer; idempotent."""
        session, self._session = self._session, None
        if session is not None:
            session.close()
        if self._rec is not None:
            self._send_blueprint(force=True)
            self._rec.flush()
            self._rec.disconnect()
            self._rec = None
        proc, self._viewer_proc = self._viewer_proc, None
        if proc is not None and proc.poll() is None:
            try:
                os.killpg(proc.pid, signal.SIGTERM)
                proc.wait(5)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                os.killpg(proc.pid, signal.SIGKILL)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="eon monitor", description=__doc__.split("\n\n")[0])
    p.add_argument("--run", help="follow only this run (default: all runs)")
    p.add_argument("--save", metavar="RRD", help="write the recording to this .rrd file")
    p.add_argument(
        "--viewer",
        default=None,
        help="'spawn' (local viewer on 127.0.0.1), a viewer URL, or 'none' "
        "(default: spawn, or none when --save is given)",
    )
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help=f"zenoh endpoint to listen on (repeatable; default {DEFAULT_ENDPOINT})")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="zenoh endpoint to connect to (repeatable)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--queue-size", type=int, default=1000, help="messages buffered per kind")
    return p  # fmt: skip


def main(argv: Sequence[str] | None = None) -> int:
    """``eon monitor [--run RUN] [--save run.rrd] [--viewer spawn|URL|none] [--listen EP]...
    [--connect EP]... [--duration S] [--queue-size N]``; returns the exit code."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    viewer = args.viewer if args.viewer is not None else ("none" if args.save else "spawn")
    try:
        monitor = Monitor(args.listen, args.connect, args.run, args.save, viewer, args.queue_size)
    except ValueError as err:
        print(f"eon monitor: {err}", file=sys.stderr)
        return 2
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *_: monitor.stop())
    try:
        monitor.run(args.duration)
    except KeyboardInterrupt:
        monitor.close()
    except RuntimeError as err:
        print(f"eon monitor: {err}", file=sys.stderr)
        return 1
    print(
        f"eon monitor: {monitor.handled} messages handled, {monitor.dropped} dropped (it fell behind), "
        f"{monitor.oversized} refused as too large, {monitor.malformed} skipped as malformed", file=sys.stderr,
    )  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
