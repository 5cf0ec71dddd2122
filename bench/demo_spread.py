"""How much the demo's figures move with the draw: its trained models evaluated again.

    python bench/demo_spread.py                  # after `make demo` (reads runs/demo)
    python bench/demo_spread.py --run runs/demo --draws 3 --room-seeds 1 2

Each model of the demo is evaluated on its validation split (a) on the demo's own rooms with the
points drawn again (``--draws`` resamplings: the per-scene seed's epoch changed) and (b) on new
rooms (``--room-seeds``: the procedural generator's seed changed, first point draw). Prints
val mAP@0.25 and @0.5 per draw and each model's range: what a re-run of the demo's evaluation on
another draw would print.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def evaluate_draw(run: Path, name: str, epoch: int, room_seed: int | None) -> dict:
    from eon.experiment import build_dataset, load_experiment
    from eon.pipeline import evaluate, load_detector
    from eon.train.trainer import SeededScenes

    overrides = [f"data.procedural.cache_dir={run / 'rooms'}"] if room_seed is None else [
        f"data.procedural.seed={room_seed}"]
    config = load_experiment(run / name / "config.yaml", overrides)
    detector = load_detector(config, run / name / "checkpoints" / "last.pt")
    dataset = SeededScenes(build_dataset(config.data, "val", train=False), config.train.seed, epoch)
    return evaluate(detector, dataset, config)


def main(argv=None) -> int:
    from eon.demo import DEMO_CONFIGS

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, default=REPO / "runs" / "demo", help="the demo's output folder")
    parser.add_argument("--draws", type=int, default=3, help="point draws of the demo's own rooms")
    parser.add_argument("--room-seeds", type=int, nargs="*", default=[1, 2], help="new room sets")
    args = parser.parse_args(argv)
    draws = [(f"demo rooms, point draw {epoch}", epoch, None) for epoch in range(args.draws)]
    draws += [(f"new rooms (seed {seed}), point draw 0", 0, seed) for seed in args.room_seeds]
    print("| draw | " + " | ".join(f"{m} @0.25 | {m} @0.5" for m in DEMO_CONFIGS) + " | lead @0.25 |")
    print("|---|" + "---|---|" * len(DEMO_CONFIGS) + "---|")
    values = {m: [] for m in DEMO_CONFIGS}
    leads = []
    for label, epoch, room_seed in draws:
        row = {m: evaluate_draw(args.run, name, epoch, room_seed) for m, name in DEMO_CONFIGS.items()}
        for m in DEMO_CONFIGS:
            values[m].append(100 * row[m]["mAP@0.25"])
        leads.append(values["EON-VoteNet"][-1] - values["VoteNet"][-1])
        cells = " | ".join(f"{100 * row[m]['mAP@0.25']:.1f} | {100 * row[m]['mAP@0.5']:.1f}" for m in DEMO_CONFIGS)
        print(f"| {label} | {cells} | {leads[-1]:+.1f} |", flush=True)
    for m, v in values.items():
        print(f"{m}: val mAP@0.25 {min(v):.1f}-{max(v):.1f} over {len(v)} draws (range {max(v) - min(v):.1f})")
    print(f"EON-VoteNet's lead: {min(leads):+.1f} to {max(leads):+.1f}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(REPO))
    raise SystemExit(main())
