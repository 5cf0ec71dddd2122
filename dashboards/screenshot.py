"""Pictures of recordings as a user sees them: the real rerun viewer, headless, to a small PNG.

The viewer renders under a virtual X server with Vulkan (Mesa's software renderer); its GL
backend cannot (it fails with "Adapter does not support drawing to texture format R32Float").
Nothing is installed here: on Debian/Ubuntu the two system packages are

    apt-get install -y xvfb mesa-vulkan-drivers

The viewer's own server is bound to 127.0.0.1 on a free port, the X server listens on no TCP
port, and both are stopped (their process groups) when the picture is taken or the time is up.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import tempfile
from glob import glob
from pathlib import Path

from dashboards.viewer import viewer_executable
from eon.train.distributed import free_port

VULKAN_ICDS = "/usr/share/vulkan/icd.d/*.json"
PACKAGES = "xvfb mesa-vulkan-drivers"


def missing_renderer() -> str | None:
    """Why the viewer cannot render here (a sentence naming what to install), or None."""
    if shutil.which("Xvfb") is None:
        return f"no Xvfb on PATH (Debian: apt-get install -y {PACKAGES})"
    if not glob(VULKAN_ICDS):
        return f"no Vulkan driver in {os.path.dirname(VULKAN_ICDS)} (Debian: apt-get install -y {PACKAGES})"
    try:
        viewer_executable()
    except ValueError as err:
        return str(err)
    return None


def _stop(proc: subprocess.Popen) -> None:
    """Stop what is left of ``proc``'s process group (it was started in a session of its own)."""
    try:
        os.killpg(proc.pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    try:
        proc.wait(5)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(5)


def start_xvfb(width: int, height: int) -> tuple[subprocess.Popen, str]:
    """An X server on a free display (``-displayfd``), in its own session; returns (process, display)."""
    read, write = os.pipe()
    cmd = ["Xvfb", "-displayfd", str(write), "-screen", "0", f"{width}x{height}x24", "-nolisten", "tcp"]
    proc = subprocess.Popen(cmd, pass_fds=(write,), start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    os.close(write)
    with os.fdopen(read) as f:
        number = f.readline().strip()  # written once the server is ready
    if not number:
        _stop(proc)
        raise RuntimeError("Xvfb did not start")
    return proc, f":{number}"


def render(rrd, png, blueprint=None, size: tuple[int, int] = (1400, 800), colors: int = 128,
           timeout: float = 240.0) -> Path:
    """Open ``rrd`` (and ``blueprint``, an .rbl) in the viewer, save what it shows to ``png``:
    ``size`` logical pixels, reduced to a palette of ``colors`` (small files, crisp text)."""
    from PIL import Image

    reason = missing_renderer()
    if reason:
        raise RuntimeError(f"cannot render {rrd}: {reason}")
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    width, height = size
    # the pointer sits at the centre of the X screen: twice the window's size keeps it off the window
    xvfb, display = start_xvfb(2 * width + 64, 2 * height + 64)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            raw = Path(tmp) / "raw.png"
            cmd = [viewer_executable(), "--renderer", "vulkan", "--bind", "127.0.0.1", "--port", str(free_port()),
                   "--window-size", f"{width}x{height}", "--screenshot-to", str(raw), str(rrd)]
            if blueprint is not None:
                cmd.append(str(blueprint))
            env = {**os.environ, "DISPLAY": display, "XDG_RUNTIME_DIR": tmp}
            viewer = subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.PIPE,
                                      stderr=subprocess.STDOUT, text=True)  # fmt: skip
            try:
                log, _ = viewer.communicate(timeout=timeout)
            except subprocess.TimeoutExpired:
                _stop(viewer)
                raise RuntimeError(f"the viewer took more than {timeout:.0f} s to render {rrd}") from None
            finally:
                _stop(viewer)
            if not raw.exists():
                raise RuntimeError(f"the viewer saved no picture of {rrd} (exit {viewer.returncode}): {log[-1500:]}")
            image = Image.open(raw).convert("RGB").resize(size, Image.LANCZOS)
            image.quantize(colors, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE).save(png, optimize=True)
    finally:
        _stop(xvfb)
    return png


def colourful_fraction(png, box: tuple[float, float, float, float] = (0, 0, 1, 1)) -> float:
    """The fraction of pixels in ``box`` (left, top, right, bottom, as fractions of the picture)
    that are saturated colours (the viewer's own interface is grey): 0 for a blank view."""
    import numpy as np
    from PIL import Image

    image = Image.open(png).convert("HSV")
    w, h = image.size
    hsv = np.asarray(image.crop((int(box[0] * w), int(box[1] * h), int(box[2] * w), int(box[3] * h))))
    return float(((hsv[..., 1] > 100) & (hsv[..., 2] > 100)).mean()) if hsv.size else 0.0
