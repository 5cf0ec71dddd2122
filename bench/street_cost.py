"""What a street setting costs: a PointRCNN / EON-PointRCNN training step at candidate settings.

    python bench/street_cost.py [--threads 1] [--runs 3]

Each detector's rows are timed interleaved in one child process (forward + loss + backward +
Adam at the config's batch size, median of --runs after a warm-up; `bench.performance`'s
group measurement), so the ratios between rows hold on a busy machine; absolute times do not.
The rows are the settings the street configs were chosen from (issue 31): points per scene, the
ground share and the RoI counts. Prints a table.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.performance import measure  # noqa: E402

# the settings shipped before (issue 31), as overrides of the current street configs
SHIPPED_BEFORE = ("data.num_points=4096", "data.ground_share=null", "loss.segmentation_balance=none",
                  "model.num_candidates=1024", "model.num_rois=100", "model.num_train_rois=128",
                  "model.roi_sampling.roi_per_scene=32")
SETTINGS = [
    ("4096 points uniform, 100/128 RoIs of 1024 (before)", SHIPPED_BEFORE),
    ("8192 points, ground share 0.25, same RoIs", (*SHIPPED_BEFORE[2:], "data.num_points=8192", "data.ground_share=0.25")),
    ("shipped: 8192 points, ground 0.25, 200/256 RoIs of all, 64 a scene", ()),
]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--runs", type=int, default=3)
    args = parser.parse_args(argv)
    print(f"training step, {args.threads} thread(s), median of {args.runs}, rows of one detector interleaved\n")
    print(f"| detector | setting | ms / step | vs first row | min-max ms |\n|---|---|---|---|---|")
    for name in ("street_pointrcnn", "street_eon_pointrcnn"):
        rows = [(label, name, list(extra)) for label, extra in SETTINGS]
        result = measure("group", args.threads, device="cpu", train=True, runs=args.runs, rows=rows)
        if "error" in result:
            print(f"| {name} | failed: {result['error']} | | | |")
            continue
        first = result["rows"][0]["ms"]
        for row in result["rows"]:
            low, high = row["spread"]
            print(f"| {name} | {row['label']} | {row['ms']:.0f} | {row['ms'] / first:.2f} | {low:.0f}-{high:.0f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
