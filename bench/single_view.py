"""SUN RGB-D's difficulty, procedurally: VoteNet against EON-VoteNet on single-view rooms, beside
the full-scan pair of the main comparison (the paper: +3.1 mAP@0.25 on SUN RGB-D, +6.3 on ScanNetV2).

    python bench/single_view.py --runs runs/study_v5 [--seeds 0] [--results docs/results.md]

The single-view configs (`procedural_single_votenet`, `procedural_single_eon_votenet`:
``data.procedural.view: single``) see each room as one Kinect-like depth frame in SUN RGB-D's
upright camera frame, so the walls stand at the camera's yaw and objects are seen from one side;
they train with VoteNet's SUN RGB-D augmentation and the main comparison's budget. Runs are
trained by `bench.study_runs.run` into ``--runs`` when missing (resumable) and reused otherwise,
so the full-scan rows are the main comparison's own runs of the same seeds.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from bench.study import mean_std, table  # noqa: E402
from bench.study_runs import run  # noqa: E402
from bench.turned_objects import write_section  # noqa: E402
from eon.experiment import load_experiment  # noqa: E402

ROWS = (("VoteNet", "full", "procedural_votenet"), ("EON-VoteNet", "full", "procedural_eon_votenet"),
        ("VoteNet", "single", "procedural_single_votenet"), ("EON-VoteNet", "single", "procedural_single_eon_votenet"))
PAPER = {("VoteNet", "full"): 50.4, ("EON-VoteNet", "full"): 56.7,  # ScanNetV2 + Scan2CAD, Table 1
         ("VoteNet", "single"): 57.4, ("EON-VoteNet", "single"): 60.5}  # SUN RGB-D, Table 2 (mAP@0.25)
START, END = "<!-- single-view: bench/single_view.py -->", "<!-- /single-view -->"


def smaller_but_consistent(full_gain: float, single_gain: float) -> str:
    """The paper's claim read off EON-VoteNet's gains (points) on full scans and single views."""
    if single_gain <= 0:
        return "does not hold"
    return "holds" if single_gain < full_gain else "half holds (EON's gain is consistent but not smaller on single views)"


def measure(runs: Path, seeds) -> dict:
    """{(method, view): [evaluation per seed]}."""
    return {(method, view): [run(config, seed, load_experiment(config).train.epochs, runs) for seed in seeds]
            for method, view, config in ROWS}


def report(results: dict, seeds) -> str:
    rows = []
    for (method, view), per_seed in results.items():
        cells = [mean_std([r[split][key] for r in per_seed]) for split in ("val", "unusual") for key in ("mAP@0.25", "mAP@0.5")]
        rows.append([method, view, *cells, f"{PAPER[method, view]:.1f}"])
    header = ["Method", "view", "val mAP@0.25", "val mAP@0.5", "unusual mAP@0.25", "unusual mAP@0.5",
              "paper mAP@0.25 (ScanNetV2 / SUN RGB-D)"]

    def gain(view, split, key="mAP@0.25"):
        per_seed = [100 * (e[split][key] - v[split][key])
                    for e, v in zip(results["EON-VoteNet", view], results["VoteNet", view])]
        return statistics.mean(per_seed), per_seed

    lines = [table(header, rows), ""]
    for split in ("val", "unusual"):
        (full, full_seeds), (single, single_seeds) = gain("full", split), gain("single", split)
        lines.append(f"- EON-VoteNet - VoteNet, {split}: full scans {full:+.1f}, single views {single:+.1f} mAP@0.25 "
                     f"(seed by seed: full {', '.join(f'{g:+.1f}' for g in full_seeds)}; "
                     f"single {', '.join(f'{g:+.1f}' for g in single_seeds)}).")
    full, single = gain("full", "val")[0], gain("single", "val")[0]
    verdict = smaller_but_consistent(full, single)
    lines.append(f"- Paper: single views make EON's gain smaller but consistent (+3.1 SUN RGB-D against +6.3 "
                 f"ScanNetV2): {verdict} here (val: {single:+.1f} against {full:+.1f}; "
                 f"{len(seeds)} seed{'s' if len(seeds) > 1 else ''}: differences of a point or two are within seed noise).")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, default=REPO / "runs" / "study", help="bench/study.py's --out")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--results", type=Path, help="write the section into this file (docs/results.md)")
    args = parser.parse_args(argv)
    results = measure(args.runs, args.seeds)
    text = report(results, args.seeds)
    print(text)
    if args.results:
        command = (f"python bench/single_view.py --runs {args.runs} --seeds {' '.join(map(str, args.seeds))} "
                   f"--results {args.results}")
        about = ("Single view: each room one Kinect-like depth frame (57 x 43 degrees, 0.4-4.5 m, Kinect depth noise) "
                 "from a camera before a wall, in SUN RGB-D's upright camera frame (walls at the camera's yaw); "
                 "VoteNet's SUN RGB-D augmentation (mirror x, yaw +-30 degrees, scale 0.85-1.15). Full: the main "
                 "comparison's runs. Same rooms, 4096 points, 66 epochs at batch 8, the same seeds on both sides; "
                 "mean ± std over seeds " + str(list(args.seeds)) + ".")
        write_section(args.results, f"## Single-view rooms: SUN RGB-D's difficulty (paper Table 2)\n\n`{command}`\n\n"
                                    f"{about}\n\n{text}", start=START, end=END)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
