"""Per-rank telemetry publisher over zenoh.

Keys (``<run>`` from the config, ``<rank>`` the torch.distributed rank)::

    eon/<run>/<rank>/config    JSON, the run's config (also answered by a queryable)
    eon/<run>/<rank>/metrics   JSON {"step", "epoch", "metrics": {name: float}}
    eon/<run>/<rank>/eval      JSON {"step", "results": {name: float | {class: float}}}
    eon/<run>/<rank>/boxes     binary envelope: probe points, GT and predicted boxes
    eon/<run>/<rank>/status    JSON status; a queryable on this key answers the latest one
    eon/<run>/<rank>/alive     liveliness token, present while the rank runs

Telemetry must never block or break training: every ``publish_*`` call validates its input,
converts tensors to numpy on the caller's thread (cheap; the caller keeps ownership of its
tensors) and hands the message to a bounded queue drained by a background thread. A full
queue drops the message and counts it in ``dropped``. Any failure (zenoh not installed, no
network, session closed underneath, bad input) logs one warning per kind of problem and is
swallowed; nothing raises into the trainer.
"""

from __future__ import annotations

import logging
import os
import queue
import threading
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from eon.telemetry import payload
from eon.telemetry.config import DEFAULT_ENDPOINT, TelemetryConfig, zenoh_config

log = logging.getLogger(__name__)

KINDS = ("config", "metrics", "eval", "boxes", "status")
_STOP = object()


def _to_numpy(x: Any) -> np.ndarray:
    """A numpy copy of a tensor / array / list (detached, on the CPU)."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.array(x, copy=True)


class Telemetry:
    """Publishes one rank's telemetry; a no-op when disabled or when zenoh cannot open.

    Args:
        config: :class:`TelemetryConfig` (None: defaults).
        rank, world_size: this process's place in the job (torchrun's RANK / WORLD_SIZE).

    Attributes:
        enabled: True while a zenoh session is open and publishing.
        dropped: messages not sent (queue full, session gone, or rejected input).
        run, rank, world_size, prefix (``eon/<run>/<rank>``).
    """

    def __init__(self, config: TelemetryConfig | None = None, rank: int = 0, world_size: int = 1):
        self.config = config or TelemetryConfig()
        self.rank, self.world_size = int(rank), int(world_size)
        self.run = self.config.run_name()
        self.prefix = f"eon/{self.run}/{self.rank}"
        self.dropped = 0
        self.enabled = False
        self._warned: set[str] = set()
        self._lock = threading.RLock()
        self._status = payload.status_message(
            self.rank, self.world_size, None, None, None, {}, time.time()
        )
        self._config_bytes: bytes | None = None
        self._queue: queue.Queue = queue.Queue(maxsize=self.config.queue_size)
        self._session = None
        self._thread: threading.Thread | None = None
        self._abort = False
        if self.config.enabled:
            self._open()

    # ------------------------------------------------------------------ set-up

    def _open(self) -> None:
        try:
            import zenoh

            connect = self.config.connect
            if not connect and not self.config.listen:
                connect = [DEFAULT_ENDPOINT]
            self._session = zenoh.open(zenoh_config(self.config.listen, connect))
            self._publishers = {
                kind: self._session.declare_publisher(
                    f"{self.prefix}/{kind}", congestion_control=zenoh.CongestionControl.DROP
                )
                for kind in KINDS
            }
            self._queryables = [
                self._session.declare_queryable(f"{self.prefix}/status", self._answer_status),
                self._session.declare_queryable(f"{self.prefix}/config", self._answer_config),
            ]
            self._token = self._session.liveliness().declare_token(f"{self.prefix}/alive")
        except Exception as err:  # zenoh missing, bad endpoint, port in use, ...
            self._warn("open", f"telemetry disabled: cannot open zenoh session ({err})")
            self._close_session()
            return
        self._thread = threading.Thread(target=self._drain, name="eon-telemetry", daemon=True)
        self._thread.start()
        self.enabled = True

    def _answer_status(self, query) -> None:
        with self._lock:
            data = payload.encode_json(self._status)
        query.reply(f"{self.prefix}/status", data)

    def _answer_config(self, query) -> None:
        with self._lock:
            data = self._config_bytes
        if data is not None:
            query.reply(f"{self.prefix}/config", data)

    def _warn(self, kind: str, message: str) -> None:
        if kind not in self._warned:
            self._warned.add(kind)
            log.warning("%s (rank %d; further such warnings suppressed)", message, self.rank)

    # ---------------------------------------------------------------- sending

    def _submit(self, kind: str, build) -> None:
        """Queue ``build()`` (-> bytes, run on the sender thread) for key ``kind``."""
        if not self.enabled:
            return
        try:
            self._queue.put_nowait((kind, build))
        except queue.Full:
            self._count_drop()
            self._warn("full", f"telemetry queue full ({self.config.queue_size}); dropping")

    def _drain(self) -> None:
        while not self._abort:
            item = self._queue.get()
            if item is _STOP:
                return
            kind, build = item
            try:
                self._publishers[kind].put(build())
            except Exception as err:  # session closed underneath, encoding bug, ...
                self._count_drop()
                self._warn("send", f"telemetry send of {kind!r} failed ({err})")

    def _count_drop(self) -> None:
        with self._lock:
            self.dropped += 1

    def _guard(self, kind: str, fn) -> None:
        """Run the caller-side part of a publish; bad input warns and drops, never raises."""
        if not self.enabled:
            return
        try:
            fn()
        except Exception as err:
            self._count_drop()
            self._warn(f"bad-{kind}", f"telemetry {kind} rejected: {err}")

    # ---------------------------------------------------------------- public

    def publish_config(self, config: Mapping[str, Any]) -> None:
        """Publish the run's config (a JSON-able dict); late monitors get it by query."""

        def fn():
            data = payload.encode_json(dict(config), default=str)  # Paths etc. as text
            with self._lock:
                self._config_bytes = data
            self._submit("config", lambda: data)

        self._guard("config", fn)

    def publish_metrics(self, step: int, epoch: int, metrics: Mapping[str, Any]) -> None:
        """Publish scalar metrics (floats, or 0-d tensors) for ``step``; updates the status."""

        def fn():
            msg = payload.metrics_message(step, epoch, metrics)
            with self._lock:
                self._status.update(step=msg["step"], epoch=msg["epoch"], time=time.time())
                self._status["metrics"] = msg["metrics"]
            self._submit("metrics", lambda: payload.encode_json(msg))

        self._guard("metrics", fn)

    def publish_eval(self, step: int, results: Mapping[str, Any]) -> None:
        """Publish evaluation results: ``{name: float}`` or ``{name: {class: float}}``; deeper
        nesting (``{split: {name: ...}}``) is flattened to ``split/name`` names."""

        def fn():
            msg = payload.eval_message(step, payload.flatten_eval(results))
            self._submit("eval", lambda: payload.encode_json(msg))

        self._guard("eval", fn)

    def publish_boxes(
        self,
        step: int,
        points: Any,
        gt_boxes: Any,
        gt_labels: Any,
        pred_boxes: Any,
        pred_labels: Any,
        pred_scores: Any,
        class_names: list[str],
    ) -> None:
        """Publish a probe scene: points [P,3], gt [K,7]/[K], predictions [D,7]/[D]/[D].

        Boxes are ``(cx, cy, cz, dx, dy, dz, yaw)`` in the scene frame; the cloud is
        subsampled (evenly, by index) to ``config.max_points``.
        """

        def fn():
            pts = _to_numpy(points)
            stride = -(-len(pts) // self.config.max_points) if len(pts) else 1
            arrays = [
                pts[::stride],
                *(_to_numpy(x) for x in (gt_boxes, gt_labels, pred_boxes, pred_labels)),
                _to_numpy(pred_scores),
            ]
            payload.check_boxes(*arrays, list(class_names))  # reject here, on the caller
            names = list(class_names)
            self._submit("boxes", lambda: payload.boxes_payload(step, *arrays, names))

        self._guard("boxes", fn)

    def update_status(
        self,
        step: int | None = None,
        epoch: int | None = None,
        checkpoint: str | os.PathLike | None = None,
        metrics: Mapping[str, Any] | None = None,
    ) -> None:
        """Update what the status queryable answers (only the given fields) and publish it."""

        def fn():
            with self._lock:
                if step is not None:
                    self._status["step"] = payload.check_int(step, "step", "status")
                if epoch is not None:
                    self._status["epoch"] = payload.check_int(epoch, "epoch", "status")
                if checkpoint is not None:
                    self._status["checkpoint"] = os.fspath(checkpoint)
                if metrics is not None:
                    self._status["metrics"] = payload.check_scalars(metrics, "metric", "status")
                self._status["time"] = time.time()
                data = payload.encode_json(self._status)
            self._submit("status", lambda: data)

        self._guard("status", fn)

    def status(self) -> dict:
        """A copy of the current status (what the queryable answers)."""
        with self._lock:
            return dict(self._status, metrics=dict(self._status["metrics"]))

    def close(self) -> None:
        """Flush what is queued (up to ``config.close_timeout`` s) and leave; idempotent."""
        if self._thread is not None:
            try:
                self._queue.put(_STOP, timeout=self.config.close_timeout)
            except queue.Full:
                pass
            self._thread.join(self.config.close_timeout)
            self._abort = True  # a sender still stuck behind a full queue quits at its next item
            self._thread = None
        self.enabled = False
        self._close_session()

    def _close_session(self) -> None:
        session, self._session = self._session, None
        if session is not None:
            try:
                session.close()  # also undeclares the token, publishers and queryables
            except Exception as err:
                self._warn("close", f"telemetry close failed ({err})")

    def __enter__(self) -> Telemetry:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_telemetry(
    config: TelemetryConfig | Mapping[str, Any] | None = None,
    rank: int | None = None,
    world_size: int | None = None,
) -> Telemetry:
    """A :class:`Telemetry` for this process; rank/world size default to torchrun's env vars.

    A dict config goes through :meth:`TelemetryConfig.from_dict` (invalid settings raise
    ``ValueError``: that is a user error worth stopping for); runtime failures never raise.
    """
    if not isinstance(config, TelemetryConfig):
        config = TelemetryConfig.from_dict(config)
    if rank is None:
        rank = int(os.environ.get("RANK", 0))
    if world_size is None:
        world_size = int(os.environ.get("WORLD_SIZE", 1))
    return Telemetry(config, rank, world_size)
