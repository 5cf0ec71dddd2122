"""Layouts of the equivariant KPConv's costly steps, forward + backward, on one thread.

What the training-step ratio EON-VoteNet / VoteNet is made of, measured op by op at the demo
configs' largest layer (8 rooms x 384 centres, 16 neighbours, 15 kernel points, 64 input
channels, 32 output channels, C_4):

- contraction over the neighbours, as EON computes it (one [K,n] @ [n,C] per branch, the
  influence rows permuted per branch), the sparse one (`model.kpconv.impl=sparse`, compiled,
  at the measured 6% density) and folded (one [K,n] @ [n,G*C] for all branches, then each
  branch's kernel rows picked from the result), beside the plain layer's single branch;
- the per-kernel-point weights ([.., K*C] @ [K*C, C']) for G branches and for one;
- batch norm of [N,C,G] features in that layout and in the channels-last one EON uses;
- how sparse the kernel influence is on a procedural room (the share of (kernel point, neighbour)
  pairs within the influence extent at each SA level of the demo configs): the dense contraction
  multiplies every zero.

Usage: python bench/contraction_bench.py [--runs 5]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch


def _ms(fn, runs: int) -> float:
    fn()
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1000 * statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    args = parser.parse_args()
    from eon.nn.kpconv import sparse_kernel_sum
    from eon.ops.allocator import reuse_freed_memory

    reuse_freed_memory()  # as `eon` commands do (EON_SYSTEM_MALLOC=1 measures glibc's default)
    torch.set_num_threads(1)
    torch.manual_seed(0)
    centres, n, k, c_in, c_out, g = 8 * 384, 16, 15, 64, 32, 4
    sigma = torch.stack([torch.randperm(k) for _ in range(g)])
    influence = torch.rand(centres, k, n)
    weight = torch.randn(k * c_in, c_out, requires_grad=True)
    per_branch = torch.randn(centres, g, n, c_in, requires_grad=True)
    folded = torch.randn(centres, n, g * c_in, requires_grad=True)
    plain = torch.randn(centres, n, c_in, requires_grad=True)
    rows = (sigma * g + torch.arange(g).unsqueeze(-1)).reshape(-1)

    def contraction_per_branch():
        branch_influence = influence.index_select(1, sigma.reshape(-1)).view(centres, g, k, n)
        (branch_influence @ per_branch).backward(torch.ones(centres, g, k, c_in))

    def contraction_folded():
        weighted = (influence @ folded).view(centres, k * g, c_in).index_select(1, rows)
        weighted.backward(torch.ones(centres, g * k, c_in))

    # the measured density (the table below): about 6% of the (kernel point, neighbour) pairs
    sparse_influence = influence * (torch.rand(centres, k, n) < 0.06)

    def contraction_sparse():
        sparse_kernel_sum(sparse_influence, per_branch, sigma).backward(torch.ones(centres, g, k, c_in))

    def contraction_plain():
        (influence @ plain).backward(torch.ones(centres, k, c_in))

    weighted_g = torch.randn(centres * g, k * c_in, requires_grad=True)
    weighted_1 = torch.randn(centres, k * c_in, requires_grad=True)

    def weights(x):
        return lambda: (x @ weight).backward(torch.ones(x.shape[0], c_out))

    norm = torch.nn.BatchNorm1d(c_out)
    features = torch.randn(centres * 8, c_out, g, requires_grad=True)  # the 8x larger first level

    def norm_group_last():
        norm(features).backward(torch.ones_like(features))

    def norm_channels_last():
        flat = norm(features.transpose(1, 2).reshape(-1, c_out)).view(-1, g, c_out).transpose(1, 2)
        flat.backward(torch.ones_like(features))

    rows_out = [
        ("contraction, EON per branch (as shipped)", contraction_per_branch),
        ("contraction, EON folded [n, G*C] + row pick", contraction_folded),
        ("contraction, EON sparse (model.kpconv.impl=sparse; 6% non-zero)", contraction_sparse),
        ("contraction, plain (one branch)", contraction_plain),
        ("kernel weights, EON (G branches)", weights(weighted_g)),
        ("kernel weights, plain", weights(weighted_1)),
        ("batch norm [N,C,G], group axis last", norm_group_last),
        ("batch norm [N,C,G], channels last (as shipped)", norm_channels_last),
    ]
    print(f"one thread, median of {args.runs}; {centres} centres x {n} neighbours, K={k}, C={c_in}->{c_out}, G={g}")
    print("| step (forward + backward) | ms |")
    print("|---|---|")
    for name, fn in rows_out:
        print(f"| {name} | {_ms(fn, args.runs):.1f} |", flush=True)
    print()
    print("| SA level (demo configs) | radius | kernel-neighbour pairs with influence > 0 |")
    print("|---|---|---|")
    for level, radius, share in influence_density():
        print(f"| {level} | {radius} | {100 * share:.1f}% |")


def influence_density():
    """(level, radius, share of nonzero influence over valid neighbours) for the demo EON config's
    SA levels on 8 procedural training rooms."""
    from eon.data.collate import collate_scenes
    from eon.experiment import build_dataset, load_experiment
    from eon.nn.kpconv import EXTENT_DIVISOR, kernel_influence, kernel_point_disposition
    from eon.nn.pointnet2 import sample_and_group

    config = load_experiment("demo_eon_votenet", [])
    scenes = build_dataset(config.data, "train", train=False)
    xyz = collate_scenes([scenes[i] for i in range(8)], config.data.max_objects)["points"]
    kp = config.model.kpconv
    out = []
    for level, (npoint, radius, nsample) in enumerate(zip(kp.npoints, kp.radii, kp.nsamples)):
        _, new_xyz, _, count, rel = sample_and_group(xyz, npoint, radius, nsample)
        valid = torch.arange(nsample) < count.unsqueeze(-1)  # [B,S,n]
        kernel = kernel_point_disposition(radius, 15, config.model.num_rotations)
        influence = kernel_influence(rel, kernel, radius / EXTENT_DIVISOR)  # [B,S,K,n]
        nonzero = ((influence > 0) & valid.unsqueeze(-2)).sum()
        out.append((level + 1, radius, float(nonzero) / float(valid.sum() * kernel.shape[0])))
        xyz = new_xyz
    return out


if __name__ == "__main__":
    main()
