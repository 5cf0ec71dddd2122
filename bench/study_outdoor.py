"""Outdoor study: PointRCNN vs EON-PointRCNN on procedural streets, beside the paper's KITTI table.

Trains ``street_pointrcnn`` and ``street_eon_pointrcnn`` under the same budget (``--epochs``, the
LR decay and BN-momentum schedule scaled to it, as in `bench/study.py`) with the same seeds (same
scenes, same augmentation draws, same initial-weight seed), evaluates both on the config's
validation streets with the KITTI protocol (3D AP, IoU 0.7 Car / 0.5 Pedestrian, Cyclist) and
returns a markdown section: our moderate 3D AP|R11 and AP|R40 per class (mean over seeds), the
full easy/moderate/hard tables, and the paper's KITTI validation table (read from its LaTeX
source) with the command that produced it. Procedural streets are not KITTI: compare the gap
between the two detectors, not the absolute numbers. Runs are reused and resumable exactly as in
`bench/study.py` (two processes, one per detector, may share ``--out``).

Usage: python bench/study_outdoor.py --epochs E --out DIR [--seeds 0 1 2] [--configs NAME ...]
       [--report-only] [--results FILE] [key=value overrides for both detectors]
"""

from __future__ import annotations

import argparse
import re
import shlex
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import bench.study_runs as study  # noqa: E402
from eon.eval.kitti import DIFFICULTIES, KITTI_CLASSES, format_kitti_table  # noqa: E402
from eon.experiment import load_experiment  # noqa: E402

CONFIGS = ("street_pointrcnn", "street_eon_pointrcnn")
PAPER = Path(__file__).resolve().parents[2] / "shared" / "seed" / "000_7279f98a0891e6e1.txt"


def paper_kitti_table(path: Path = PAPER) -> dict[str, list[float]]:
    """{method: [Car E, M, H, Pedestrian E, M, H, Cyclist E, M, H]} from the paper's
    ``tbl:cmp_kitti`` table (KITTI val, 3D AP in percent)."""
    text = Path(path).read_text()
    label = text.index(r"\label{tbl:cmp_kitti}")
    start = text.rindex(r"\begin{table", 0, label)
    body = text[text.index(r"\midrule", start) + len(r"\midrule"): text.index(r"\bottomrule", start)]
    rows = {}
    for line in body.split(r"\\"):
        cells = [c.strip() for c in line.split("&")]
        if len(cells) != 10:
            continue
        name = re.sub(r"~?\\cite\{[^}]*\}", "", cells[0]).replace(r"\model", "EON").strip()
        rows[name] = [float(re.sub(r"\\textbf\{([^}]*)\}", r"\1", c)) for c in cells[1:]]
    if not rows:
        raise ValueError(f"{path}: no rows found in the KITTI table (tbl:cmp_kitti)")
    return rows


def _mean(values) -> float | None:
    values = [v for v in values if v is not None]
    return sum(values) / len(values) if values else None


def mean_results(runs: list[dict]) -> dict:
    """Element-wise mean over seeds of `evaluate_kitti` results (None where no seed has a value)."""
    first = runs[0]
    return {c: {m: {ap: {d: _mean(r[c][m][ap][d] for r in runs) for d in DIFFICULTIES} for ap in first[c][m]}
                for m in first[c]} for c in first}


def outdoor_section(out_dir, epochs: int, seeds=(0,), configs=CONFIGS, overrides=()) -> str:
    """Train (or reuse) every run in ``out_dir`` and return the markdown section (module doc);
    ``overrides`` (key=value) apply to both detectors."""
    out_dir = Path(out_dir)
    seeds = tuple(seeds)
    runs = {name: [study.run(name, s, epochs, out_dir, overrides) for s in seeds] for name in configs}
    ours = {name: mean_results([r["val"] for r in rs]) for name, rs in runs.items()}
    command = f"python bench/study_outdoor.py --epochs {epochs} --out {out_dir} --seeds {' '.join(map(str, seeds))}"
    command += "".join(f" {shlex.quote(o)}" for o in overrides)
    street = load_experiment(configs[0], list(overrides)).data.street
    steps = runs[configs[0]][0]["_meta"]["steps"]

    lines = [
        "## Outdoor: PointRCNN vs EON-PointRCNN (procedural streets)",
        "",
        f"Budget: {epochs} epochs of {street.num_train_scenes} training streets ({steps} optimizer steps) per "
        f"detector, seeds {list(seeds)} (identical for both), evaluated on {street.num_val_scenes} validation "
        "streets with the KITTI protocol (3D AP, IoU 0.7 Car, 0.5 Pedestrian / Cyclist); mean over seeds; "
        "one CPU thread per training process.",
        "",
        "| Method | " + " | ".join(f"{c} mod. R11 | {c} mod. R40" for c in KITTI_CLASSES) + " | train min |",
        "|---" * (1 + 2 * len(KITTI_CLASSES) + 1) + "|",
    ]
    for name in configs:
        cells = []
        for c in KITTI_CLASSES:
            for ap in ("AP11", "AP40"):
                v = ours[name][c]["3d"][ap]["moderate"]
                cells.append("-" if v is None else f"{v:.2f}")
        train_min = _mean(r["_meta"]["train_seconds"] for r in runs[name]) / 60
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {train_min:.0f} |")
    lines += ["", "Ours, all difficulties (3D AP):", "", "```", format_kitti_table(ours, "3d", "AP11"), "",
              format_kitti_table(ours, "3d", "AP40"), "```"]
    paper = paper_kitti_table()
    lines += [
        "",
        "The paper's Table (KITTI validation set, 3D AP; it does not say which recall positions):",
        "",
        "| Method | " + " | ".join(f"{c} {d}" for c in KITTI_CLASSES for d in ("E", "M", "H")) + " |",
        "|---" * 10 + "|",
    ]
    lines += [f"| {name} | " + " | ".join(f"{v:.2f}" for v in values) + " |" for name, values in paper.items()]
    lines += ["", f"Produced by: `{command}`", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, required=True, help="training epochs per detector and seed")
    parser.add_argument("--out", type=Path, required=True, help="folder for the runs")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=CONFIGS,
                        help="train only these (a second process can train the other)")
    parser.add_argument("--report-only", action="store_true", help="tabulate finished runs, train nothing")
    parser.add_argument("--results", type=Path, help="also write the section to this file")
    parser.add_argument("overrides", nargs="*", help="key=value config overrides for both detectors")
    args = parser.parse_args(argv)
    if args.epochs < 1:
        parser.error("--epochs must be >= 1")
    study.REPORT_ONLY = args.report_only
    try:
        text = outdoor_section(args.out, args.epochs, args.seeds, tuple(args.configs), args.overrides)
    except study.NotRun as missing:
        print(f"not run yet: {missing}", file=sys.stderr)
        return 1
    if args.results:
        args.results.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
