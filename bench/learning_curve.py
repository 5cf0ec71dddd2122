"""The study's learning curves: val (and unusual) mAP@0.25 vs training step for each detector,
from the eval files of the runs `bench/study.py` trained, as a rerun recording and as a PNG.

    python bench/learning_curve.py --runs runs/study    # -> docs/learning_curve.png, runs/learning_curve.rrd
    python bench/learning_curve.py --runs runs/study --png curves.png --rrd curves.rrd

Runs are the folders ``<config>_s<seed>`` of the main comparison (`bench.study.MAIN_CONFIGS`;
``<config>_e<epochs>_s<seed>`` with ``--epochs`` other than the configs' own), every seed
finished (a run still training is left out); each point is the mean over the seeds evaluated at
that step. Where the study continued a
run past the budget (``<run>_to<epochs>``, `bench/study.py --extend-epochs`), the continuation's
folder stands for it: its curve is the run's and goes on past the budget. The PNG is
rendered by the rerun viewer (dashboards/screenshot.py: Xvfb + Vulkan, nothing installed here).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from bench.screenshots import check_size  # noqa: E402
from bench.study import EXTEND_EPOCHS, MAIN_CONFIGS, SHIPPED_EPOCHS  # noqa: E402
from bench.study_runs import continuation_name, run_name  # noqa: E402
from dashboards.curves import learning_curve_picture  # noqa: E402


def study_run_dirs(runs: Path, epochs: int, extend_epochs: int) -> dict[str, list[Path]]:
    """{method: the folders of its finished runs, one a seed}, each run's continuation past the
    budget standing for it when the study finished one."""
    found = {}
    for method, name in MAIN_CONFIGS:
        found[method] = []
        for run_dir in sorted(runs.glob(run_name(name, "*", epochs))):
            if not run_dir.name.rsplit("_s", 1)[1].isdigit() or not (run_dir / "study_eval.json").is_file():
                continue  # a continuation (it stands for its run below), or a run still training
            seed = int(run_dir.name.rsplit("_s", 1)[1])
            continuation = runs / continuation_name(name, seed, epochs, extend_epochs)
            found[method].append(continuation if (continuation / "study_eval.json").is_file() else run_dir)
    return found


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=Path, required=True, help="the study's output folder (bench/study.py --out)")
    parser.add_argument("--epochs", type=int, help="the study's --epochs (default: the configs' own)")
    parser.add_argument("--extend-epochs", type=int, default=EXTEND_EPOCHS,
                        help="the study's --extend-epochs: runs continued to it are drawn to their end (default %(default)s)")
    parser.add_argument("--png", type=Path, default=REPO / "docs" / "learning_curve.png")
    parser.add_argument("--rrd", type=Path, default=REPO / "runs" / "learning_curve.rrd", help="the recording")
    args = parser.parse_args(argv)
    epochs = args.epochs or SHIPPED_EPOCHS
    runs = study_run_dirs(args.runs, epochs, args.extend_epochs)
    if not any(runs.values()):
        patterns = ", ".join(run_name(name, "*", epochs) for _, name in MAIN_CONFIGS)
        raise SystemExit(f"learning_curve: no runs {patterns} in {args.runs}")
    curves = learning_curve_picture(args.rrd, args.png, runs)
    for method, by_split in curves.items():
        for split, curve in by_split.items():
            points = ", ".join(f"{step}: {100 * value:.1f}" for step, value, _ in curve)
            print(f"{method:<12} {split:<8} {points}")
    print(f"wrote {args.rrd} (open it with: rerun {args.rrd})")
    check_size(args.png)
    return 0


if __name__ == "__main__":
    sys.exit(main())
