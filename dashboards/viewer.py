"""The rerun viewer binary (used by `services.monitor` and the screenshots)."""

from __future__ import annotations

import os
import shutil
import sys


def viewer_executable() -> str:
    """The `rerun` viewer: on PATH, or next to this Python (a virtual environment's bin)."""
    exe = shutil.which("rerun") or os.path.join(os.path.dirname(sys.executable), "rerun")
    if not os.path.exists(exe):
        raise ValueError("cannot start a viewer: no `rerun` executable on PATH")
    return exe
