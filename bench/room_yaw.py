"""mAP against the room's yaw: trained detectors on validation rooms turned whole, and the
remedies for scans of unknown orientation.

    python bench/room_yaw.py --runs runs/study_v5 [--seed 0] [--results docs/results.md]
    python bench/room_yaw.py --runs runs/study_v5 --models procedural_votenet procedural_eon_votenet

Every validation room (points and boxes, resampled and featurised as the model sees them) is
turned about +z through the origin by 0 to 90 degrees in steps of 7.5 and evaluated (val
mAP@0.25 and @0.5). Exact C_4 equivariance makes EON-VoteNet's mAP the same at 0 and 90 (the
curve repeats every 90 degrees); between them it is measured. The procedural rooms are
axis-aligned up to a 5-degree jitter (as ScanNet scans are); the main pair trains with that
alignment, the remedies (`REMEDIES`) with wider rotation augmentation or more bins. Every model
must have been trained by bench/study.py into ``--runs`` (``python bench/study.py`` or, for one
config, `bench.study_runs.run`). Writes the table, a PNG of mAP@0.25 against the yaw and, with
--results, the section of docs/results.md between its markers.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from bench.turned_objects import COLORS as MAIN_COLORS, MODELS, plot_lines, trained_models, write_section  # noqa: E402

ANGLES_DEG = tuple(7.5 * k for k in range(13))
START, END = "<!-- room-yaw: bench/room_yaw.py -->", "<!-- /room-yaw -->"
# the cheapest remedies the paper's design suggests (issue 27): augmentation over one cell of the
# group for EON (the quarter turns are exact), any yaw for VoteNet, and twice the bins
REMEDIES = (("VoteNet, any-yaw aug.", "procedural_votenet_yaw180"),
            ("EON-VoteNet, +-45 aug.", "procedural_eon_votenet_yaw45"),
            ("EON-VoteNet, N=8", "procedural_eon_votenet_n8"))
COLORS = {**MAIN_COLORS, "VoteNet, any-yaw aug.": (200, 60, 40), "EON-VoteNet, +-45 aug.": (40, 170, 80),
          "EON-VoteNet, N=8": (150, 80, 200)}


class TurnedRooms:
    """``dataset``'s scenes turned by ``degrees`` about +z (points and gt boxes)."""

    def __init__(self, dataset, degrees: float):
        self.dataset, self.angle = dataset, math.radians(degrees)

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int):
        from eon.data.transforms import rotate_scene_yaw

        return rotate_scene_yaw(self.dataset[index], self.angle)


def measure(runs: Path, seed: int, models) -> dict:
    """{method: [(mAP@0.25, mAP@0.5) per angle]}. Each model's curve is kept in
    ``<runs>/room_yaw.json`` with its checkpoint's size and time, and reused while they match."""
    from eon.pipeline import eval_datasets, evaluate

    cache_file = runs / "room_yaw.json"
    cache = json.loads(cache_file.read_text()) if cache_file.is_file() else {}
    results = {}
    for method, name in models:
        checkpoint = runs / f"{name}_s{seed}" / "checkpoints" / "last.pt"
        stamp = [checkpoint.stat().st_size, checkpoint.stat().st_mtime, list(ANGLES_DEG)] if checkpoint.is_file() else None
        if stamp is not None and cache.get(name, {}).get("stamp") == stamp:
            results[method] = [tuple(v) for v in cache[name]["curve"]]
            continue
        _, config, detector = next(trained_models(runs, seed, [(method, name)]))  # loads it (or names the missing run)
        rooms = eval_datasets(config)["val"]
        results[method] = []
        for degrees in ANGLES_DEG:
            r = evaluate(detector, TurnedRooms(rooms, degrees), config)
            results[method].append((r["mAP@0.25"], r["mAP@0.5"]))
            print(f"{method} {degrees:g} deg: {100 * r['mAP@0.25']:.1f} / {100 * r['mAP@0.5']:.1f}", file=sys.stderr)
        cache[name] = {"stamp": [checkpoint.stat().st_size, checkpoint.stat().st_mtime, list(ANGLES_DEG)],
                       "curve": results[method]}
        cache_file.write_text(json.dumps(cache, indent=1))
    return results


def table(results: dict) -> str:
    header = ["room yaw (deg)"] + [f"{m} mAP@{t}" for m in results for t in ("0.25", "0.5")]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for i, degrees in enumerate(ANGLES_DEG):
        cells = [f"{degrees:g}"] + [f"{100 * v:.1f}" for m in results for v in results[m][i]]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def summary(results: dict) -> str:
    """Per model: mAP@0.25 of the aligned rooms (0 degrees), the mean over the yaws (what a
    uniformly random room yaw gets on average: exact for the C_4 models, whose curve repeats every
    90 degrees) and the worst yaw."""
    lines = ["| model | aligned (0 deg) | mean over yaws | worst yaw (deg) |", "|---|---|---|---|"]
    for method, values in results.items():
        at = [v[0] for v in values]
        worst = min(range(len(at)), key=at.__getitem__)
        lines.append(f"| {method} | {100 * at[0]:.1f} | {100 * statistics.mean(at):.1f} | "
                     f"{100 * at[worst]:.1f} ({ANGLES_DEG[worst]:g}) |")
    return "\n".join(lines)


NOISE = 3.0  # points of mAP@0.25: twice the main comparison's seed std (about 1.5)


def verdicts(results: dict) -> str:
    """Per model: robust to any yaw (its worst yaw within `NOISE` of its aligned rooms) and, against
    the model trained as the main comparison trains it, whether aligned rooms lost accuracy."""
    lines = []
    for method, values in results.items():
        at = [100 * v[0] for v in values]
        robust = min(at) >= at[0] - NOISE
        line = (f"- {method}: {'robust' if robust else 'not robust'} to the room's yaw (worst {min(at):.1f} against "
                f"{at[0]:.1f} aligned)")
        base = "EON-VoteNet" if method.startswith("EON") else "VoteNet"
        if method != base and base in results:
            loss = 100 * results[base][0][0] - at[0]
            line += (f"; aligned rooms {'keep their accuracy' if loss < NOISE else 'lose accuracy'} "
                     f"({at[0]:.1f} against {base}'s {100 * results[base][0][0]:.1f})")
        lines.append(line + ".")
    return "\n".join(lines)


def main(argv=None) -> int:
    known = dict(MODELS + REMEDIES)
    by_config = {config: method for method, config in known.items()}
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, default=REPO / "runs" / "study", help="bench/study.py's --out")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--models", nargs="+", choices=sorted(by_config), default=list(by_config),
                        metavar="CONFIG", help=f"the trained configs to turn (default: all of {sorted(by_config)})")
    parser.add_argument("--png", type=Path, default=REPO / "docs" / "room_yaw.png")
    parser.add_argument("--results", type=Path, help="write the section into this file (docs/results.md)")
    args = parser.parse_args(argv)
    results = measure(args.runs, args.seed, [(by_config[c], c) for c in args.models])
    text = summary(results) + "\n\n" + verdicts(results) + "\n\n" + table(results)
    print(text)
    plot_lines(args.png, ANGLES_DEG, [("val mAP@0.25 vs the room's yaw (deg)",
                                        {m: [v[0] for v in values] for m, values in results.items()})], COLORS)
    if args.results:
        models = "" if args.models == list(by_config) else " --models " + " ".join(args.models)
        command = f"python bench/room_yaw.py --runs {args.runs} --seed {args.seed}{models} --results {args.results}"
        about = (f"The 40 validation rooms turned whole by each angle; trained checkpoints "
                 f"`{args.runs.name}/<config>_s{args.seed}` at the main comparison's budget (configs: "
                 + ", ".join(f"{m}: `{c}`" for c, m in by_config.items() if c in args.models)
                 + "). One point draw; the main table's seed spread (about 1-2 points) applies.")
        write_section(args.results, f"## mAP against the room's yaw\n\n`{command}`\n\n{about}\n\n"
                                    f"![val mAP@0.25 vs room yaw]({args.png.name})\n\n{text}", start=START, end=END)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
