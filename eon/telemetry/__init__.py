"""Live telemetry: each training rank publishes metrics, probe boxes and status over zenoh.

zenoh is imported only when a session is opened, so ``import eon.telemetry`` stays light.
"""

from eon.telemetry.config import DEFAULT_ENDPOINT, TelemetryConfig
from eon.telemetry.publisher import Telemetry, open_telemetry

__all__ = ["DEFAULT_ENDPOINT", "Telemetry", "TelemetryConfig", "open_telemetry"]
