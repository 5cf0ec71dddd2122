"""What keeping freed memory (`eon.ops.allocator`) does to a training step.

The setting is process-wide, so the two conditions run in separate child processes, alternated
(reuse, glibc default, reuse, ...) ``--rounds`` times; each child times VoteNet and EON-VoteNet
(procedural configs, dense KPConv) interleaved, median of ``--runs``, one thread. The table gives
the median over rounds and each child's peak RSS.

    python bench/allocator_bench.py [--rounds 3] [--runs 3]
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from bench.performance import TRAINING_GROUPS, measure  # noqa: E402

CONDITIONS = {"memory reused (eon's default)": {}, "glibc's default (EON_SYSTEM_MALLOC=1)": {"EON_SYSTEM_MALLOC": "1"}}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--runs", type=int, default=3)
    args = parser.parse_args(argv)
    rows = TRAINING_GROUPS[0][:2]  # VoteNet, EON-VoteNet
    results = {name: [] for name in CONDITIONS}
    for _ in range(args.rounds):
        for name, env in CONDITIONS.items():
            result = measure("group", 1, env=env, rows=rows, points=None, runs=args.runs, device="cpu", train=True)
            if "error" in result:
                print(f"{name}: {result['error']}", file=sys.stderr)
                return 1
            results[name].append(result)
    print(f"training step, one thread, median over {args.rounds} alternated child processes (each: median of {args.runs})")
    print("| malloc | " + " | ".join(f"{label} ms" for label, _, _ in rows) + " | EON / plain | peak RSS MB |")
    print("|---|" + "---|" * (len(rows) + 2))
    for name, runs in results.items():
        ms = [statistics.median(r["rows"][i]["ms"] for r in runs) for i in range(len(rows))]
        peak = statistics.median(r["peak_mb"] for r in runs)
        print(f"| {name} | " + " | ".join(f"{m:.0f}" for m in ms) + f" | {ms[1] / ms[0]:.2f} | {peak:.0f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
