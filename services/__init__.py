"""Long-running EON processes (the telemetry monitor). Submodules import zenoh/rerun lazily."""
