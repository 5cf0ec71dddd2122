"""Telemetry settings and the zenoh session config built from them.

Defaults are loopback-only: a training rank connects to ``tcp/127.0.0.1:7447`` (where
``eon monitor`` listens by default), listens nowhere, and multicast/gossip scouting are off, so
nothing is exposed beyond the machine unless the user asks for it.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
# A key-expression chunk: no separators, wildcards or special characters of zenoh.
_CHUNK = re.compile(r"^[A-Za-z0-9_.\-]+$")
_ENDPOINT = re.compile(r"^[a-z0-9]+/\S+$")
_PORT = re.compile(r"^(?:tcp|udp|tls|quic|ws)/.+:(\d+)(?:#.*)?$")


def check_run_name(run: str, source: str = "telemetry run") -> str:
    """A run name usable as one zenoh key chunk (letters, digits, ``_ . -``)."""
    if not isinstance(run, str) or not _CHUNK.match(run):
        raise ValueError(
            f"{source}: run name {run!r} must be non-empty letters, digits, '_', '.' or '-'"
        )
    return run


def check_endpoints(endpoints: Any, what: str) -> list[str]:
    """A list of zenoh endpoint strings such as ``tcp/127.0.0.1:7447``."""
    if isinstance(endpoints, str) or not isinstance(endpoints, Sequence):
        raise ValueError(f"telemetry {what} must be a list of endpoints, got {endpoints!r}")
    for ep in endpoints:
        if not isinstance(ep, str) or not _ENDPOINT.match(ep):
            raise ValueError(
                f"telemetry {what}: bad endpoint {ep!r} (expected e.g. 'tcp/127.0.0.1:7447')"
            )
        port = _PORT.search(ep)
        if port and not 0 <= int(port.group(1)) <= 65535:
            raise ValueError(f"telemetry {what}: endpoint {ep!r} has port {port.group(1)}, outside 0-65535")
    return list(endpoints)


@dataclass
class TelemetryConfig:
    """How a training rank publishes telemetry.

    run: run name (key ``eon/<run>/<rank>/...``); None -> ``$EON_RUN`` or ``"default"``.
    listen / connect: zenoh endpoints; both empty -> connect to :data:`DEFAULT_ENDPOINT`.
    probe_every: publish a probe scene (points + boxes) every this many steps (0: never).
    queue_size: messages buffered for the sender thread; beyond that they are dropped.
    max_points: probe clouds are subsampled to at most this many points.
    close_timeout: seconds ``close()`` waits for the queue to drain.
    """

    enabled: bool = True
    run: str | None = None
    listen: list[str] = field(default_factory=list)
    connect: list[str] = field(default_factory=list)
    probe_every: int = 50
    queue_size: int = 1000
    max_points: int = 20000
    close_timeout: float = 2.0

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ValueError(f"telemetry enabled must be true/false, got {self.enabled!r}")
        if self.run is not None:
            check_run_name(self.run)
        self.listen = check_endpoints(self.listen, "listen")
        self.connect = check_endpoints(self.connect, "connect")
        for name, low in (("probe_every", 0), ("queue_size", 1), ("max_points", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"telemetry {name} must be an integer >= {low}, got {value!r}")
        if not isinstance(self.close_timeout, (int, float)) or not self.close_timeout >= 0:
            raise ValueError(f"telemetry close_timeout must be >= 0, got {self.close_timeout!r}")

    @classmethod
    def from_dict(cls, values: Mapping[str, Any] | None) -> TelemetryConfig:
        """Build from a YAML/JSON mapping; unknown keys raise ``ValueError``."""
        values = dict(values or {})
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown telemetry settings {unknown}; known: {sorted(known)}")
        return cls(**values)

    def run_name(self) -> str:
        """The resolved run name."""
        return check_run_name(self.run or os.environ.get("EON_RUN") or "default", "EON_RUN")

    def should_probe(self, step: int) -> bool:
        """Whether the trainer should publish a probe scene at ``step``."""
        return self.enabled and self.probe_every > 0 and step % self.probe_every == 0


def zenoh_config(listen: Sequence[str], connect: Sequence[str]):
    """A ``zenoh.Config`` in peer mode on exactly these endpoints, scouting off."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("peer"))
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    # Open at once even when no peer is up yet (the default waits 0.5 s for scouting), and
    # retry a missing peer every second at most rather than backing off to 4 s.
    conf.insert_json5("scouting/delay", "0")
    conf.insert_json5(
        "connect/retry", "{period_init_ms: 250, period_max_ms: 1000, period_increase_factor: 2}"
    )
    return conf
