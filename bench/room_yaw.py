"""mAP against the room's yaw: trained VoteNet and EON-VoteNet on validation rooms turned whole.

    python bench/room_yaw.py --runs runs/study_v5 [--seed 0] [--results docs/results.md]

Every validation room (points and boxes, resampled and featurised as the model sees them) is
turned about +z through the origin by 0 to 90 degrees in steps of 7.5 and evaluated (val
mAP@0.25 and @0.5). Exact C_4 equivariance makes EON-VoteNet's mAP the same at 0 and 90 (the
curve repeats every 90 degrees); between them it is measured. The procedural rooms are
axis-aligned up to a 5-degree jitter (as ScanNet scans are), and both models train with that
alignment, so the curve shows what a user scanning a room of unknown orientation gets.
Writes the table (and, with --results, its section of docs/results.md between its markers).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from bench.turned_objects import trained_models, write_section  # noqa: E402

ANGLES_DEG = tuple(7.5 * k for k in range(13))
START, END = "<!-- room-yaw: bench/room_yaw.py -->", "<!-- /room-yaw -->"


class TurnedRooms:
    """``dataset``'s scenes turned by ``degrees`` about +z (points and gt boxes)."""

    def __init__(self, dataset, degrees: float):
        self.dataset, self.angle = dataset, math.radians(degrees)

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int):
        from eon.data.transforms import rotate_scene_yaw

        return rotate_scene_yaw(self.dataset[index], self.angle)


def measure(runs: Path, seed: int) -> dict:
    """{model: [(mAP@0.25, mAP@0.5) per angle]}."""
    from eon.pipeline import eval_datasets, evaluate

    results = {}
    for method, config, detector in trained_models(runs, seed):
        rooms = eval_datasets(config)["val"]
        results[method] = []
        for degrees in ANGLES_DEG:
            r = evaluate(detector, TurnedRooms(rooms, degrees), config)
            results[method].append((r["mAP@0.25"], r["mAP@0.5"]))
            print(f"{method} {degrees:g} deg: {100 * r['mAP@0.25']:.1f} / {100 * r['mAP@0.5']:.1f}", file=sys.stderr)
    return results


def table(results: dict) -> str:
    header = ["room yaw (deg)"] + [f"{m} mAP@{t}" for m in results for t in ("0.25", "0.5")]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for i, degrees in enumerate(ANGLES_DEG):
        cells = [f"{degrees:g}"] + [f"{100 * v:.1f}" for m in results for v in results[m][i]]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, default=REPO / "runs" / "study", help="bench/study.py's --out")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--results", type=Path, help="write the section into this file (docs/results.md)")
    args = parser.parse_args(argv)
    results = measure(args.runs, args.seed)
    text = table(results)
    print(text)
    if args.results:
        command = f"python bench/room_yaw.py --runs {args.runs} --seed {args.seed} --results {args.results}"
        about = (f"The 40 validation rooms turned whole by each angle; trained checkpoints "
                 f"`{args.runs.name}/<config>_s{args.seed}` (the main comparison's budget, rooms aligned up to 5 "
                 "degrees in training). One point draw; the main table's seed spread (about 1-2 points) applies.")
        write_section(args.results, f"## mAP against the room's yaw\n\n`{command}`\n\n{about}\n\n{text}",
                      start=START, end=END)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
