"""The paper's Figure 1 measured: objects turned in place, VoteNet against EON-VoteNet.

    python bench/turned_objects.py                        # the study's seed-0 checkpoints
    python bench/turned_objects.py --runs runs/study_v5 --rooms 40 --draws 2 --results docs/results.md

Every object of ``--rooms`` validation rooms is turned in place (its points and its box, about
the box's vertical axis) by 0 to 90 degrees in steps of 7.5, the rest of the room fixed, and
matched to the detection of highest 3D IoU (`eon.verify.turned_objects`). Per angle and model:
the detection rate (IoU >= 0.25) and the matched IoU, centre, size and yaw errors. Each figure is
the mean over ``--draws`` point re-draws of the rooms (the resampling seed), with the spread
between draws (max - min) beside it. Writes the table (and, with --results, the section of
docs/results.md between its markers) and a PNG of IoU and detection rate against the angle.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

MODELS = (("VoteNet", "procedural_votenet"), ("EON-VoteNet", "procedural_eon_votenet"))
COLORS = {"VoteNet": (240, 150, 40), "EON-VoteNet": (70, 150, 255)}
START, END = "<!-- turned-objects: bench/turned_objects.py -->", "<!-- /turned-objects -->"


def rooms(config, num_rooms: int, draw: int):
    """``num_rooms`` validation rooms as the model sees them, points drawn with seed ``draw``."""
    from eon.data.collate import collate_scenes
    from eon.experiment import build_dataset
    from eon.train.trainer import SeededScenes

    dataset = SeededScenes(build_dataset(config.data, "val", train=False), draw, 0)
    return collate_scenes([dataset[i] for i in range(min(num_rooms, len(dataset)))], config.data.max_objects)


def trained_models(runs: Path, seed: int, models=MODELS):
    """(method, config, detector) of each (method, config name) of ``models`` trained by
    bench/study.py in ``runs`` at ``seed``."""
    from eon.experiment import load_experiment
    from eon.pipeline import load_detector

    for method, name in models:
        checkpoint = runs / f"{name}_s{seed}" / "checkpoints" / "last.pt"
        if not checkpoint.is_file():
            raise SystemExit(f"no checkpoint {checkpoint} (train it with bench/study.py --out {runs})")
        config = load_experiment(name)
        yield method, config, load_detector(config, checkpoint)


def measure(runs: Path, num_rooms: int, draws: int, seed: int) -> dict:
    """{model: [TurnedObjects per draw]}."""
    from eon.verify import turned_objects

    results = {}
    for method, config, detector in trained_models(runs, seed):
        results[method] = [turned_objects(detector, rooms(config, num_rooms, draw)) for draw in range(draws)]
        print(f"{method}: {results[method][0].num_objects} objects a draw, {draws} draws", file=sys.stderr)
    return results


def _cell(draws, field: str, i: int, scale: float = 1.0, digits: int = 2) -> str:
    values = [scale * (getattr(d, field)[i] if field == "rate" else getattr(d, field)[i][0]) for d in draws]
    mean = sum(values) / len(values)
    spread = max(values) - min(values)
    return f"{mean:.{digits}f}" + (f" ({spread:.{digits}f})" if len(values) > 1 else "")


def table(results: dict) -> str:
    first = next(iter(results.values()))[0]
    header = ["angle (deg)"] + [f"{m} {what}" for m in results for what in ("detected %", "IoU", "centre m", "size", "yaw deg")]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for i, angle in enumerate(first.angles_deg):
        cells = [f"{angle:g}"]
        for draws in results.values():
            cells += [_cell(draws, "rate", i, 100, 1), _cell(draws, "iou", i), _cell(draws, "centre", i),
                      _cell(draws, "size", i), _cell(draws, "yaw", i, 1, 1)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def save_curves(results: dict, path: Path) -> None:
    """The mean curves (over draws) as JSON beside the runs, for the study's summary of claims."""
    import json

    curves = {}
    for method, draws in results.items():
        angles = draws[0].angles_deg
        curves[method] = {"angles_deg": list(angles),
                          "iou": [sum(d.iou[i][0] for d in draws) / len(draws) for i in range(len(angles))],
                          "rate": [sum(d.rate[i] for d in draws) / len(draws) for i in range(len(angles))]}
    path.write_text(json.dumps(curves, indent=1))


def plot(results: dict, png: Path) -> Path:
    """Matched IoU and detection rate against the angle, a line per model."""
    angles = next(iter(results.values()))[0].angles_deg
    panels = []
    for title, field in (("matched 3D IoU", "iou"), ("detected (IoU >= 0.25)", "rate")):
        lines = {method: [sum((d.rate[i] if field == "rate" else d.iou[i][0]) for d in draws) / len(draws)
                          for i in range(len(angles))] for method, draws in results.items()}
        panels.append((f"{title} vs angle the objects are turned (deg)", lines))
    return plot_lines(png, angles, panels, COLORS)


def plot_lines(png: Path, xs, panels, colors: dict, top: float = 1.0) -> Path:
    """Side-by-side panels of lines over ``xs`` (0-90 degrees): ``panels`` is [(title, {name:
    [y per x]})], y in [0, top]; drawn with PIL (no viewer needed)."""
    from PIL import Image, ImageDraw

    width, height, pad = 550 * len(panels), 420, 60
    image = Image.new("RGB", (width, height), "white")
    draw = ImageDraw.Draw(image)
    panel_w = (width - (len(panels) + 1) * pad) // len(panels)
    for p, (title, lines) in enumerate(panels):
        x0, y0, x1, y1 = pad + p * (panel_w + pad), pad, pad + p * (panel_w + pad) + panel_w, height - pad
        draw.rectangle([x0, y0, x1, y1], outline="black")
        draw.text((x0, y0 - 20), title, fill="black")
        for tick in range(0, 91, 15):
            x = x0 + (x1 - x0) * tick / 90
            draw.line([x, y1, x, y1 + 5], fill="black")
            draw.text((x - 6, y1 + 8), str(tick), fill="black")
        for k in range(0, 5):
            y = y1 - (y1 - y0) * k / 4
            draw.line([x0 - 5, y, x0, y], fill="black")
            draw.text((x0 - 32, y - 6), f"{top * k / 4:.2f}", fill="black")
        for m, (name, values) in enumerate(lines.items()):
            points = [(x0 + (x1 - x0) * a / 90, y1 - (y1 - y0) * v / top) for a, v in zip(xs, values)]
            draw.line(points, fill=colors[name], width=3)
            for x, y in points:
                draw.ellipse([x - 3, y - 3, x + 3, y + 3], fill=colors[name])
            draw.text((x0 + 10, y0 + 10 + 16 * m), name, fill=colors[name])
    png.parent.mkdir(parents=True, exist_ok=True)
    image.save(png)
    return png


def write_section(path: Path, text: str, start: str = START, end: str = END) -> None:
    """Put ``text`` between the markers ``start`` and ``end`` of ``path`` (appended when absent)."""
    doc = path.read_text() if path.is_file() else ""
    block = f"{start}\n{text}\n{end}"
    if start in doc and end in doc:
        doc = doc[: doc.index(start)] + block + doc[doc.index(end) + len(end):]
    else:
        doc = doc.rstrip("\n") + "\n\n" + block + "\n"
    path.write_text(doc)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, default=REPO / "runs" / "study", help="bench/study.py's --out")
    parser.add_argument("--seed", type=int, default=0, help="the training seed of the runs to load")
    parser.add_argument("--rooms", type=int, default=40)
    parser.add_argument("--draws", type=int, default=2)
    parser.add_argument("--png", type=Path, default=REPO / "docs" / "turned_objects.png")
    parser.add_argument("--results", type=Path, help="write the section into this file (docs/results.md)")
    args = parser.parse_args(argv)
    results = measure(args.runs, args.rooms, args.draws, args.seed)
    text = table(results)
    num = next(iter(results.values()))[0].num_objects
    about = (f"Every object of {args.rooms} validation rooms ({num} objects) turned in place, the rest of the room "
             f"fixed; trained checkpoints `{args.runs.name}/<config>_s{args.seed}`; each cell the mean over {args.draws} "
             "point re-draws, (the spread between draws) beside it; IoU, centre, size (relative, length and width may "
             "swap) and yaw (modulo the object's symmetry) of the detection best overlapping the turned box.")
    print(about + "\n\n" + text)
    plot(results, args.png)
    save_curves(results, args.runs / "turned_objects.json")
    if args.results:
        command = (f"python bench/turned_objects.py --runs {args.runs} --seed {args.seed} --rooms {args.rooms} "
                   f"--draws {args.draws} --results {args.results}")
        write_section(args.results, f"## Objects turned in place (the paper's Figure 1)\n\n`{command}`\n\n{about}\n\n"
                                    f"![matched IoU and detection rate vs angle]({args.png.name})\n\n{text}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
