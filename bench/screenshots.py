"""`make screenshots`: pictures of the demo's recording and of a training dashboard, rendered by
the real rerun viewer (headless: Xvfb + Vulkan, see dashboards/screenshot.py; it installs
nothing: on Debian ``apt-get install -y xvfb mesa-vulkan-drivers``), for the README.

    python bench/screenshots.py                  # the demo of runs/demo (`make demo`), and a short training
    python bench/screenshots.py --demo DIR --out docs --work runs/screenshots

1. docs/demo.png: the demo recording (`eon.demo.write_recording`) written afresh from the
   checkpoints of ``--demo`` (an `eon demo` folder: <config>/checkpoints/last.pt per model).
2. docs/training.png and docs/training_detection.png: the monitor's recording of a short
   training (`eon train demo_votenet` on a few rooms, telemetry to an `eon monitor` in this
   process, 127.0.0.1 only), its Training tab and its Detection tab.
Each PNG is checked to be under 300 kB; the recordings stay in ``--work``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

MAX_PNG_BYTES = 300_000
# a short training: 6 steps per epoch on 48 rooms, an evaluation on 8 + 8 rooms after each of 5
# epochs, the learning rate decayed for the last one; one thread (about 2 minutes on a laptop core)
TRAINING = ("demo_votenet", [
    "data.procedural.num_train_scenes=48", "data.procedural.num_val_scenes=8", "train.epochs=5",
    "train.lr_decay_epochs=[4]", "train.bn_momentum_step=2", "train.log_every=1", "train.num_threads=1",
    "eval.every_epochs=1", "telemetry.enabled=true", "telemetry.probe_every=6",
])  # fmt: skip


def demo_recording(demo_dir: Path, rrd: Path) -> Path:
    """The demo's recording, written by this commit's code from the checkpoints in ``demo_dir``."""
    from eon.demo import DEMO_CONFIGS, write_recording
    from eon.experiment import load_experiment
    from eon.pipeline import load_detector

    detectors, config = {}, None
    for method, name in DEMO_CONFIGS.items():
        checkpoint = demo_dir / name / "checkpoints" / "last.pt"
        if not checkpoint.is_file():
            raise SystemExit(f"screenshots: no {checkpoint}: run `make demo` first, or pass --demo DIR")
        config = load_experiment(name)
        detectors[method] = load_detector(config, checkpoint)
    return write_recording(rrd, detectors, config)


def training_recording(work: Path, rrd: Path):
    """A short `eon train` with telemetry, recorded by a monitor in this process; returns the monitor."""
    from eon.train.distributed import free_port
    from services.monitor import Monitor

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run_dir = work / "training"
    shutil.rmtree(run_dir, ignore_errors=True)  # a fresh run, not a resumed one
    name, overrides = TRAINING
    command = [sys.executable, "-m", "eon.cli", "train", name, *overrides, "telemetry.run=screenshots",
               f"telemetry.connect=[{endpoint}]", "--out", os.path.relpath(run_dir, REPO)]  # shown in the log
    monitor = Monitor(listen=[endpoint], save_path=rrd)
    monitor.start()
    thread = threading.Thread(target=monitor.run)
    thread.start()
    try:
        print(f"[screenshots] training: {' '.join(command[1:])}", flush=True)
        env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
        subprocess.run(command, cwd=REPO, env=env, check=True, timeout=1200)
        time.sleep(1.0)  # the last messages and the leave event
    finally:
        monitor.stop()
        thread.join(30)
    return monitor


def detection_tab_blueprint(monitor, path: Path) -> Path:
    """The monitor's last blueprint with the Detection tab in front, as an .rbl file."""
    from dashboards.blueprints import monitor_blueprint
    from services.monitor import APP_ID

    blueprint = monitor_blueprint(monitor.metric_names, list(monitor.streams), monitor.eval_names,
                                  monitor.metric_max, active_tab=1)  # fmt: skip
    blueprint.save(APP_ID, str(path))
    return path


def check_size(png: Path) -> None:
    size = png.stat().st_size
    print(f"[screenshots] {png}: {size / 1000:.0f} kB", flush=True)
    if size > MAX_PNG_BYTES:
        raise SystemExit(f"screenshots: {png} is {size} bytes, over {MAX_PNG_BYTES}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--demo", type=Path, default=REPO / "runs" / "demo", help="an `eon demo` output folder")
    parser.add_argument("--out", type=Path, default=REPO / "docs", help="where the PNGs go")
    parser.add_argument("--work", type=Path, default=REPO / "runs" / "screenshots", help="recordings, training run")
    args = parser.parse_args(argv)

    from dashboards.screenshot import missing_renderer, render

    reason = missing_renderer()
    if reason:
        raise SystemExit(f"screenshots: the viewer cannot render here: {reason}")
    args.work.mkdir(parents=True, exist_ok=True)
    demo = demo_recording(args.demo, args.work / "demo.rrd")
    check_size(render(demo, args.out / "demo.png", size=(1400, 760)))
    training = args.work / "training.rrd"
    monitor = training_recording(args.work, training)
    check_size(render(training, args.out / "training.png", size=(1400, 900)))
    detection = detection_tab_blueprint(monitor, args.work / "training_detection.rbl")
    check_size(render(training, args.out / "training_detection.png", detection, size=(1400, 800)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
