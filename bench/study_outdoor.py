"""Outdoor study: PointRCNN vs EON-PointRCNN on procedural streets, beside the paper's KITTI table.

Trains ``street_pointrcnn`` and ``street_eon_pointrcnn`` for the same number of optimizer steps
with the same seeds (same scenes, same augmentation draws), evaluates both on the config's
validation streets with the KITTI protocol (3D AP, IoU 0.7 Car / 0.5 Pedestrian, Cyclist) and
returns a markdown section: our moderate 3D AP|R11 and AP|R40 per class (mean over seeds), the
full easy/moderate/hard tables, and the paper's KITTI validation table (read from its LaTeX
source) with the command that produced it. Procedural streets are not KITTI: compare the gap
between the two detectors, not the absolute numbers.

Usage: python bench/study_outdoor.py --steps N --out DIR [--seeds 0 1 2] [key=value overrides]
"""

from __future__ import annotations

import argparse
import re
import shlex
import sys
import time
from pathlib import Path

from eon.eval.kitti import DIFFICULTIES, KITTI_CLASSES, format_kitti_table
from eon.experiment import load_experiment
from eon.pipeline import evaluate, eval_datasets, load_detector, train, write_json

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


def train_and_evaluate(name: str, out_dir: Path, steps: int, seed: int, overrides=()) -> dict:
    """Train config ``name`` for ``steps`` steps with ``train.seed=seed``; evaluate its val split.
    Returns {"results": KITTI results, "train_s": seconds, "eval_s": seconds}."""
    config = load_experiment(name, [*overrides, f"train.seed={seed}"])
    run_dir = out_dir / f"{name}_seed{seed}"
    tick = time.perf_counter()
    train(config, run_dir, max_steps=steps)
    train_s = time.perf_counter() - tick
    detector = load_detector(config, run_dir / "checkpoints" / "last.pt")
    tick = time.perf_counter()
    results = evaluate(detector, eval_datasets(config)["val"], config)
    return {"results": results, "train_s": train_s, "eval_s": time.perf_counter() - tick,
            "val_scenes": config.data.street.num_val_scenes}


def outdoor_section(out_dir, steps: int, seeds=(0,), overrides=()) -> str:
    """Run the study (see the module doc) in ``out_dir`` and return its markdown section."""
    out_dir = Path(out_dir)
    seeds = tuple(seeds)
    runs = {name: [train_and_evaluate(name, out_dir, steps, s, overrides) for s in seeds] for name in CONFIGS}
    ours = {name: mean_results([r["results"] for r in rs]) for name, rs in runs.items()}
    write_json(out_dir / "outdoor_results.json", {"steps": steps, "seeds": seeds, "overrides": list(overrides),
                                                   "runs": runs, "mean": ours})
    command = f"python bench/study_outdoor.py --steps {steps} --out {out_dir} --seeds {' '.join(map(str, seeds))}"
    if overrides:
        command += " " + " ".join(shlex.quote(o) for o in overrides)

    lines = [
        "## Outdoor: PointRCNN vs EON-PointRCNN (procedural streets)",
        "",
        f"Budget: {steps} optimizer steps per detector, seeds {list(seeds)} (identical for both), "
        f"evaluated on {runs[CONFIGS[0]][0]['val_scenes']} validation streets with the KITTI protocol "
        "(3D AP, IoU 0.7 Car, 0.5 Pedestrian / Cyclist); mean over seeds."
        + (f" Overrides: `{' '.join(overrides)}`." if overrides else ""),
        "",
        "| Method | " + " | ".join(f"{c} mod. R11 | {c} mod. R40" for c in KITTI_CLASSES) + " | train s | eval s |",
        "|---" * (1 + 2 * len(KITTI_CLASSES) + 2) + "|",
    ]
    for name in CONFIGS:
        cells = []
        for c in KITTI_CLASSES:
            for ap in ("AP11", "AP40"):
                v = ours[name][c]["3d"][ap]["moderate"]
                cells.append("-" if v is None else f"{v:.2f}")
        train_s = _mean(r["train_s"] for r in runs[name])
        eval_s = _mean(r["eval_s"] for r in runs[name])
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {train_s:.1f} | {eval_s:.1f} |")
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
    parser.add_argument("--steps", type=int, required=True, help="optimizer steps per detector and seed")
    parser.add_argument("--out", required=True, help="folder for the runs and outdoor_results.json")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("overrides", nargs="*", help="key=value config overrides for both detectors")
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error("--steps must be >= 1")
    print(outdoor_section(args.out, args.steps, args.seeds, args.overrides))
    return 0


if __name__ == "__main__":
    sys.exit(main())
