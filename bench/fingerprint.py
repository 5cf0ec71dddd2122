"""A fixed-seed fingerprint of the detectors: 20 training steps' losses and one checkpoint's metrics.

    python bench/fingerprint.py --out runs/fingerprint/before.json          # record
    python bench/fingerprint.py --out runs/fingerprint/after.json --check runs/fingerprint/before.json

Each detector trains 20 steps from its shipped procedural config (small data, one thread, seed 0)
through `eon.pipeline.train`, so the config loading, dataset, graph, loss, trainer and evaluation
all take part; the record is every logged loss (full float precision) and the final evaluation's
headline numbers. ``--check`` compares with an earlier record bitwise and exits 1 on any change:
the proof that a refactor changed nothing (issue 26). Floats depend on the CPU's kernels and the
thread count, so compare records made on one machine.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

# name -> (config, overrides making the run small)
DETECTORS = {
    "VoteNet": ("procedural_votenet", ["data.procedural.num_train_scenes=16", "data.procedural.num_val_scenes=4"]),
    "EON-VoteNet": ("procedural_eon_votenet", ["data.procedural.num_train_scenes=16", "data.procedural.num_val_scenes=4"]),
    "EON-Liu et al.": ("procedural_eon_group_free",
                       ["data.procedural.num_train_scenes=16", "data.procedural.num_val_scenes=4"]),
    "EON-PointRCNN": ("street_eon_pointrcnn", ["data.street.num_train_scenes=8", "data.street.num_val_scenes=4"]),
}
STEPS = 20  # 10 epochs of 2 batches (each config's batch size, the scene counts above)
COMMON = ["train.log_every=1", "train.num_threads=1", "train.seed=0", "train.epochs=10", "train.lr_decay_epochs=[7]",
          "train.bn_momentum_step=4", "eval.every_epochs=0"]


def fingerprint(config_name: str, overrides: list[str], run_dir: Path) -> dict:
    from eon.experiment import load_experiment
    from eon.pipeline import train

    config = load_experiment(config_name, [*overrides, *COMMON])
    summary = train(config, run_dir)
    losses = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines() if line.strip()]
    steps = [{k: v for k, v in row.items() if k == "step" or k.startswith("loss/")} for row in losses]
    evaluation = [json.loads(line) for line in (run_dir / "eval.jsonl").read_text().splitlines() if line.strip()]
    if len(steps) != STEPS:
        raise RuntimeError(f"{config_name}: {len(steps)} steps logged, expected {STEPS}")
    return {"config": config_name, "losses": steps,
            "eval": evaluation[-1]["results"] if evaluation else None}


def compare(before: dict, after: dict) -> list[str]:
    """The differences between two records, one line each (empty: bitwise identical)."""
    problems = []
    for name in sorted(set(before) | set(after)):
        if name not in before or name not in after:
            problems.append(f"{name}: only in {'the new' if name in after else 'the old'} record")
        elif before[name] != after[name]:
            old, new = before[name], after[name]
            for key in ("config", "losses", "eval"):
                if old.get(key) != new.get(key):
                    problems.append(f"{name}: {key} differ ({json.dumps(old.get(key))[:200]} vs "
                                    f"{json.dumps(new.get(key))[:200]})")
    return problems


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="write the record (JSON) here")
    parser.add_argument("--check", help="an earlier record to compare with, bitwise")
    parser.add_argument("--only", nargs="*", choices=sorted(DETECTORS), help="a subset of the detectors")
    args = parser.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    record = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, (config_name, overrides) in DETECTORS.items():
            if args.only and name not in args.only:
                continue
            record[name] = fingerprint(config_name, overrides, Path(tmp) / config_name)
            print(f"{name}: total loss at steps 1/{STEPS}: {record[name]['losses'][0].get('loss/total')} / "
                  f"{record[name]['losses'][-1].get('loss/total')}", flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(record, indent=1) + "\n")
    print(f"wrote {args.out}")
    if args.check:
        before = json.loads(Path(args.check).read_text())
        if args.only:
            before = {k: v for k, v in before.items() if k in args.only}
        problems = compare(before, record)
        print("identical to " + args.check if not problems else "\n".join(problems))
        return 1 if problems else 0
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    raise SystemExit(main())
