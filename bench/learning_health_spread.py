"""The spread of the learning-health tests' quantities under changes of float order.

Another CPU sums floats in another order, so the same seeded training lands elsewhere. This script
makes such changes on one machine -- the torch thread count, the seed, a 1e-7 relative perturbation
of the initial weights -- and, for builds broken on purpose, shows how far below they stay. It
trains the overfit protocol of tests/detectors/overfit.py and records mAP@0.25 on the trained
rooms and the foreground vote ratio every ``--every`` steps.

    .venv/bin/python bench/learning_health_spread.py --out runs/learning_health --jobs 2   # ~45 min on 2 cores
    .venv/bin/python bench/learning_health_spread.py --out runs/learning_health --report-only

(the figures in tests/detectors/test_learning_health.py come from its defaults, 400 steps).

Each run is one line of ``OUT/runs.jsonl`` (finished runs are skipped when re-run); the report is
min / median / max over the variants, per config and step, and each broken build's worst value.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from tests.detectors.overfit import SABOTAGES  # noqa: E402  (the builds broken on purpose)

CONFIGS = ("procedural_votenet", "procedural_eon_votenet")
PERTURBATION = 1e-7  # relative, on every initial weight
# builds broken on purpose: each must stay far below the thresholds


def variants(seeds, two_thread_seeds, perturbed_seeds, sabotage_seeds):
    """The healthy runs (1 thread; 2 threads; weights perturbed by PERTURBATION) and the broken builds."""
    for config in CONFIGS:
        for seed, threads, perturb in ([(s, 1, 0.0) for s in seeds] + [(s, 2, 0.0) for s in two_thread_seeds]
                                       + [(s, 1, PERTURBATION) for s in perturbed_seeds]):
            yield {"config": config, "seed": seed, "threads": threads, "perturb": perturb, "sabotage": None}
        for sabotage in SABOTAGES:
            if sabotage == "unrotated_resumption" and config == "procedural_votenet":
                continue  # C_1: every region frame is the identity, nothing to break
            for seed in sabotage_seeds:
                yield {"config": config, "seed": seed, "threads": 1, "perturb": 0.0, "sabotage": sabotage}


def key(variant: dict) -> str:
    return json.dumps({k: variant[k] for k in ("config", "seed", "threads", "perturb", "sabotage")}, sort_keys=True)


def run_one(variant: dict, steps: int, every: int) -> dict:
    """Train one variant in this process; returns its record with the curve."""
    import torch

    from tests.detectors.overfit import overfit_config, overfit_map, train_overfit, vote_ratio

    torch.set_num_threads(variant["threads"])
    config = overfit_config(variant["config"], steps, variant["seed"], variant["sabotage"])
    curve = []

    def on_eval(step, detector, rooms):
        curve.append({"step": step, "map": overfit_map(detector, rooms, config),
                      "vote_ratio": vote_ratio(detector, rooms, config)})

    with tempfile.TemporaryDirectory() as run_dir:
        train_overfit(config, Path(run_dir) / "run", perturb=variant["perturb"], eval_every=every,
                      on_eval=on_eval, sabotage=variant["sabotage"])
    return {**variant, "curve": curve}


WINDOW = 3  # the tests' mAP: the mean of the last 3 checkpoints (tests/detectors/test_learning_health.py)


def windowed(record: dict) -> dict[int, tuple[float, float]]:
    """{step: (mean mAP of the WINDOW checkpoints ending at step, vote ratio at step)}."""
    curve = record["curve"]
    return {curve[i]["step"]: (statistics.mean(p["map"] for p in curve[i - WINDOW + 1:i + 1]), curve[i]["vote_ratio"])
            for i in range(WINDOW - 1, len(curve))}


def report(records: list[dict], min_step: int = 200) -> str:
    """Per config and step: the healthy runs' windowed mAP and vote ratio (min / median / max),
    each broken build's best mAP and lowest vote ratio (the values nearest to passing)."""
    lines = []
    for config in CONFIGS:
        healthy = [r for r in records if r["config"] == config and r["sabotage"] is None]
        if not healthy:
            continue
        lines.append(f"{config}: {len(healthy)} healthy runs "
                     f"(seed, threads, perturbation: {', '.join(sorted('/'.join(map(str, (r['seed'], r['threads'], r['perturb']))) for r in healthy))})")
        sabotages = [name for name in SABOTAGES if any(r["config"] == config and r["sabotage"] == name for r in records)]
        lines.append(f"| step | mAP@0.25 (mean of {WINDOW}) min / median / max | vote ratio min / median / max | "
                     + " | ".join(f"{name}: best mAP / lowest ratio" for name in sabotages) + " |")
        lines.append("|---" * (3 + len(sabotages)) + "|")
        curves = [windowed(r) for r in healthy]
        broken_curves = {name: [windowed(r) for r in records if r["config"] == config and r["sabotage"] == name]
                         for name in sabotages}
        steps = sorted(set.intersection(*(set(c) for c in curves)))
        for step in (s for s in steps if s >= min_step):
            maps = [c[step][0] for c in curves]
            ratios = [c[step][1] for c in curves]
            cells = []
            for name in sabotages:
                broken = [c[step] for c in broken_curves[name] if step in c]
                cells.append(f"{max(b[0] for b in broken):.3f} / {min(b[1] for b in broken):.3f} ({len(broken)} runs)")
            lines.append(f"| {step} | {min(maps):.3f} / {statistics.median(maps):.3f} / {max(maps):.3f} | "
                         f"{min(ratios):.3f} / {statistics.median(ratios):.3f} / {max(ratios):.3f} | "
                         + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=REPO / "runs" / "learning_health")
    parser.add_argument("--steps", type=int, default=400, help="train every variant this long")
    parser.add_argument("--every", type=int, default=25, help="record the curve every this many steps")
    parser.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2], help="healthy runs at 1 thread")
    parser.add_argument("--two-thread-seeds", type=int, nargs="*", default=[0], help="healthy runs at 2 threads")
    parser.add_argument("--perturbed-seeds", type=int, nargs="*", default=[0, 1],
                        help=f"healthy runs with the initial weights perturbed by {PERTURBATION:g}")
    parser.add_argument("--sabotage-seeds", type=int, nargs="*", default=[0, 1], help="runs of each broken build")
    parser.add_argument("--jobs", type=int, default=1, help="variants trained at once (child processes)")
    parser.add_argument("--report-only", action="store_true")
    parser.add_argument("--one", help=argparse.SUPPRESS)  # a child: one variant's JSON
    args = parser.parse_args(argv)

    if args.one:
        print(json.dumps(run_one(json.loads(args.one), args.steps, args.every)))
        return 0

    args.out.mkdir(parents=True, exist_ok=True)
    results = args.out / "runs.jsonl"
    done = {}
    if results.exists():
        for line in results.read_text().splitlines():
            record = json.loads(line)
            if record["curve"] and record["curve"][-1]["step"] >= args.steps:
                done[key(record)] = record
    todo = [v for v in variants(args.seeds, args.two_thread_seeds, args.perturbed_seeds, args.sabotage_seeds) if key(v) not in done]
    if not args.report_only:
        running: list[tuple[dict, subprocess.Popen]] = []
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        while todo or running:
            busy = sum(v["threads"] for v, _ in running)
            # a 2-thread variant runs alone: a busy core slows 2-thread torch several-fold
            if todo and (not running or busy + todo[0]["threads"] <= args.jobs) and (todo[0]["threads"] == 1 or not running):
                variant = todo.pop(0)
                child_env = {**env, "OMP_NUM_THREADS": str(variant["threads"])}
                proc = subprocess.Popen([sys.executable, __file__, "--one", json.dumps(variant), "--steps", str(args.steps),
                                         "--every", str(args.every)], stdout=subprocess.PIPE, env=child_env, text=True)
                running.append((variant, proc))
                continue
            variant, proc = running.pop(0)
            out, _ = proc.communicate()
            if proc.returncode != 0:
                print(f"variant {key(variant)} failed (exit {proc.returncode})", file=sys.stderr)
                continue
            record = json.loads(out.strip().splitlines()[-1])
            with open(results, "a") as f:
                f.write(json.dumps(record) + "\n")
            done[key(record)] = record
            print(f"done {key(record)}: final mAP {record['curve'][-1]['map']:.3f}", flush=True)
    print(report(list(done.values())))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
