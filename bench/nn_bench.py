"""Forward+backward time and parameter counts of the full-size backbones on random scenes.

Usage: python bench/nn_bench.py [--batch 2] [--points 20000] [--threads N] [--repeats 2]
"""

from __future__ import annotations

import argparse
import time

import torch

from eon.nn import KPConvBackbone, PointNet2Backbone, count_parameters


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--points", type=int, default=20000)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: leave the default)")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    gen = torch.Generator().manual_seed(0)
    # a 6 m x 6 m x 2.5 m room-sized random cloud, height as the single input feature
    xyz = torch.rand(args.batch, args.points, 3, generator=gen) * torch.tensor([6.0, 6.0, 2.5])
    xyz, height = xyz.to(args.device), xyz[..., 2:].clone().to(args.device)
    print(f"device={args.device} threads={torch.get_num_threads()} batch={args.batch} points={args.points}")
    for name, make in (("KPConvBackbone", KPConvBackbone), ("PointNet2Backbone", PointNet2Backbone)):
        for g in (1, 4):
            torch.manual_seed(0)
            net = make(1, num_rotations=g).to(args.device).train()
            times = []
            for _ in range(args.repeats):
                start = time.perf_counter()
                _, features, _ = net(xyz, height)
                features.square().mean().backward()
                if args.device != "cpu":
                    torch.cuda.synchronize()
                times.append(time.perf_counter() - start)
                net.zero_grad(set_to_none=True)
            print(
                f"{name:18s} N={g}  params={count_parameters(net):>9,d}  seeds={tuple(features.shape)}  "
                f"fwd+bwd best {min(times):.2f} s (of {args.repeats})"
            )


if __name__ == "__main__":
    main()
