"""Time and peak memory of one training step (forward + loss + backward + Adam step) on CPU.

Each detector runs in its own child process, so ``ru_maxrss`` (the peak resident set size of the
process) is that detector's peak; "before" is the RSS peak once the model and the batch are built.
Scenes are procedural rooms resampled to ``--points`` points (height feature), full-size configs
(KPConv backbone, 10 classes, 12 heading bins, 256 proposals). Target: under 8 GB peak.

Usage: python bench/train_step.py [--detectors votenet eon_votenet] [--batch 2] [--points 20000]
       [--threads N] [--steps 1] [--backbone kpconv]
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import time


def _rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # Linux: kilobytes


def run_one(args) -> None:
    import torch

    from eon.data.classes import PROCEDURAL_MEAN_SIZES
    from eon.data.collate import collate_scenes
    from eon.data.synthetic.indoor import ProceduralIndoor
    from eon.data.transforms import Compose, HeightFeature, ResamplePoints
    from eon.models.votenet.config import VoteNetConfig, VoteNetLossConfig
    from eon.models.votenet.graph import build_votenet, build_votenet_loss

    if args.threads:
        torch.set_num_threads(args.threads)
    n = 1 if args.detector in ("votenet", "votenet_nocs") else 4
    config = VoteNetConfig(detector=args.detector, backbone=args.backbone, num_rotations=n)
    torch.manual_seed(0)
    model = build_votenet(config, PROCEDURAL_MEAN_SIZES).train()
    loss_module = build_votenet_loss(config, VoteNetLossConfig(), model)
    optimiser = torch.optim.Adam(model.parameters(), lr=1e-3)
    transform = Compose([ResamplePoints(args.points, seed=0), HeightFeature()])
    dataset = ProceduralIndoor("train", args.batch, seed=0, transform=transform)
    batch = collate_scenes([dataset[i] for i in range(args.batch)], max_objects=64)
    before = _rss_gb()
    times = []
    for _ in range(args.steps):
        start = time.perf_counter()
        losses = loss_module(model(batch.clone()))
        optimiser.zero_grad()
        losses["loss", "total"].backward()
        optimiser.step()
        times.append(time.perf_counter() - start)
    print(f"{args.detector:<18} {args.backbone:<9} step {min(times):7.2f} s   peak RSS {_rss_gb():5.2f} GB"
          f"   (before the step {before:4.2f} GB)   loss {float(losses['loss', 'total'].detach()):.2f}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--detectors", nargs="+", default=["votenet", "eon_votenet"])
    parser.add_argument("--detector", help=argparse.SUPPRESS)  # the child process's one detector
    parser.add_argument("--backbone", default="kpconv", choices=["kpconv", "pointnet2"])
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--points", type=int, default=20000)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: leave the default)")
    parser.add_argument("--steps", type=int, default=1, help="steps to run; the fastest is printed")
    args = parser.parse_args()
    if args.detector:
        run_one(args)
        return
    print(f"batch {args.batch}, {args.points} points, CPU, threads {args.threads or 'default'}")
    common = ["--backbone", args.backbone, "--batch", str(args.batch), "--points", str(args.points),
              "--threads", str(args.threads), "--steps", str(args.steps)]
    for detector in args.detectors:
        subprocess.run([sys.executable, __file__, "--detector", detector, *common], check=True)


if __name__ == "__main__":
    main()
