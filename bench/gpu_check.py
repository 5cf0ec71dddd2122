"""`make gpu-check`: the GPU path in one short run, ready for a machine with a CUDA device.

    python bench/gpu_check.py [--device cuda] [--steps 100] [--out runs/gpu_check]

1. trains ``--steps`` steps of procedural_eon_votenet on the device (`eon.pipeline.train`) and
   evaluates its last checkpoint on ``--eval-scenes`` validation rooms (mAP@0.25 / 0.5);
2. checks the equivariance contract of every EON config in ``VERIFY_CONFIGS`` on the device
   (`eon.verify`: the tie rules must hold with the device's kernels too), with
   ``torch.use_deterministic_algorithms(True, warn_only=True)`` so every non-deterministic op the
   models run is named;
3. times inference at 40k points for each detector pair of `bench.performance.INFERENCE_GROUPS`,
   interleaved in this process, median of ``--runs``, beside the paper's TitanRTX times
   (VoteNet 85.3 ms, EON-VoteNet 92.8 ms).

Prints one markdown report and writes it to OUT/gpu_check.md. ``--device cpu`` runs the same
check on the CPU (what the test suite does, at a tiny size).
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

TRAIN_CONFIG = "procedural_eon_votenet"
VERIFY_CONFIGS = ("procedural_eon_votenet", "procedural_eon_votenet_pointnet2", "procedural_eon_group_free",
                  "street_eon_pointrcnn")


def train_and_evaluate(device: str, steps: int, out: Path, overrides: list[str], eval_scenes: int) -> list[str]:
    from eon.experiment import build_dataset, load_experiment
    from eon.pipeline import evaluate, load_detector, train

    config = load_experiment(TRAIN_CONFIG, [f"train.device={device}", *overrides])
    start = time.perf_counter()
    train(config, out / "train", max_steps=steps)
    seconds = time.perf_counter() - start
    # stopped by max_steps inside an epoch, `train` evaluates nothing: evaluate the last checkpoint
    detector = load_detector(config, out / "train" / "checkpoints" / "last.pt", device=device)
    rooms = build_dataset(config.data, "val", train=False)
    result = evaluate(detector, rooms, config, max_scenes=eval_scenes)
    return [f"### Training: {TRAIN_CONFIG}, {steps} steps on {device}", "",
            f"{seconds:.0f} s ({config.train.batch_size * steps / seconds:.1f} scenes/s); val mAP@0.25 "
            f"{100 * result['mAP@0.25']:.1f}, mAP@0.5 {100 * result['mAP@0.5']:.1f} on "
            f"{min(eval_scenes, len(rooms))} rooms.", ""]


def verify_on(device: str, names, overrides: list[str]) -> tuple[list[str], bool]:
    import torch

    from eon.experiment import load_experiment
    from eon.pipeline import load_detector
    from eon.verify import probe_batch, verify

    lines = [f"### Equivariance on {device} (`eon verify`, untrained weights, C_4)", "",
             "| config | worst deviation | verdict | non-deterministic ops named by torch |", "|---|---|---|---|"]
    all_passed = True
    torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        for name in names:
            config = load_experiment(name, [f"train.device={device}", *overrides])
            detector = load_detector(config, None).to(device)
            n = config.model.num_rotations if config.model.num_rotations > 1 else 4
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                report = verify(detector, probe_batch(config, 2).to(device), n)
            ops = sorted({str(w.message).split(" does not have a deterministic")[0] for w in caught
                          if "deterministic" in str(w.message)})
            all_passed &= report.passed
            lines.append(f"| {name} | {report.worst:.2e} | {'exact' if report.passed else 'NOT equivariant'} | "
                         f"{', '.join(ops) or 'none'} |")
            print(lines[-1], flush=True)
    finally:
        torch.use_deterministic_algorithms(False)
    return lines + [""], all_passed


def time_inference(device: str, runs: int, points: int | None, groups) -> list[str]:
    from bench.performance import PAPER_GPU_MS, child_group

    lines = [f"### Inference on {device}, batch 1 (each group interleaved in one process, median of {runs})", "",
             "| detector (config) | points | ms (min-max) | EON / plain | paper (TitanRTX) ms |", "|---|---|---|---|---|"]
    for group_points, rows in groups:
        result = child_group({"device": device, "train": False, "rows": rows, "points": points or group_points,
                              "runs": runs})
        plain = result["rows"][0]
        for row in result["rows"]:
            ratio = "" if row is plain or not row["label"].startswith("EON") else f"{row['ms'] / plain['ms']:.2f}"
            paper = PAPER_GPU_MS.get(row["label"], "")
            lines.append(f"| {row['label']} ({row['config']}) | {points or group_points} | {row['ms']:.1f} "
                         f"({row['spread'][0]:.1f}-{row['spread'][1]:.1f}) | {ratio} | {paper} |")
            print(lines[-1], flush=True)
    return lines + [""]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--eval-scenes", type=int, default=40)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--points", type=int, default=None, help="inference points (default: each group's, 40k indoors)")
    parser.add_argument("--groups", type=int, nargs="*", default=None,
                        help="which of bench.performance.INFERENCE_GROUPS to time (default: all)")
    parser.add_argument("--verify", nargs="*", default=list(VERIFY_CONFIGS), help="EON configs to verify")
    parser.add_argument("--overrides", nargs="*", default=[], help="config overrides for training and verify")
    parser.add_argument("--out", type=Path, default=REPO / "runs" / "gpu_check")
    args = parser.parse_args(argv)

    import torch

    from bench.performance import INFERENCE_GROUPS
    from eon.ops.allocator import reuse_freed_memory

    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print(f"gpu_check: no CUDA device here (torch {torch.__version__}, built for CUDA {torch.version.cuda}); "
              "run it on a GPU machine, or --device cpu for the same check on the CPU", file=sys.stderr)
        return 2
    reuse_freed_memory()
    name = torch.cuda.get_device_name(args.device) if args.device.startswith("cuda") else "CPU"
    args.out.mkdir(parents=True, exist_ok=True)
    lines = [f"## GPU check (`python bench/gpu_check.py {' '.join(argv if argv is not None else sys.argv[1:])}`)", "",
             f"{args.device}: {name}; torch {torch.__version__}.", ""]
    lines += train_and_evaluate(args.device, args.steps, args.out, args.overrides, args.eval_scenes)
    print("\n".join(lines), flush=True)
    verified, passed = verify_on(args.device, args.verify, args.overrides)
    lines += verified
    groups = INFERENCE_GROUPS if args.groups is None else [INFERENCE_GROUPS[i] for i in args.groups]
    lines += time_inference(args.device, args.runs, args.points, groups)
    report = "\n".join(lines)
    (args.out / "gpu_check.md").write_text(report + "\n")
    print("\n" + report + f"\nwrote {args.out / 'gpu_check.md'}")
    return 0 if passed else 1


if __name__ == "__main__":
    raise SystemExit(main())
