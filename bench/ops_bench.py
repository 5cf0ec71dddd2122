"""Benchmark eon.ops: torch path vs fast CPU path, side by side.

    .venv/bin/python bench/ops_bench.py [--sizes 20000 40000 80000] [--runs 3] [--threads 1]

For each cloud size: FPS (P -> 2048), ball query (2048 FPS centres, r=0.2, k=64) and 3-NN
interpolation (1024 known points -> all P points, 64 channels), on a room-like cloud (floor,
walls and box surfaces in an 8 x 8 x 3 m room). Time = median wall time over --runs calls after
a warm-up call (the torch path, much slower, gets one call). Memory = peak resident-set growth
during one call, measured in a child process (Linux: the peak is reset through
/proc/self/clear_refs and read as VmHWM), so torch and numpy allocations count the same way;
there glibc's mmap threshold is pinned at 128 KiB so that freed buffers leave the RSS instead of
piling up in the heap (that pinning slows allocation, hence the separate process). Torch runs
single-threaded by default: on a busy 2-core machine OpenMP spin-waiting made 2 threads over 10x
slower than 1. Also checks that both paths return identical results.
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import json
import statistics
import subprocess
import sys
import time

import numpy as np
import torch

from eon.ops import ball_query, farthest_point_sample, three_interpolate


def room_cloud(num: int, seed: int = 0) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    k = num // 5
    floor = np.c_[rng.random(k) * 8, rng.random(k) * 8, np.zeros(k)]
    walls = [np.c_[rng.random(k) * 8, np.full(k, y), rng.random(k) * 3] for y in (0.0, 8.0)]
    side = np.c_[np.zeros(k), rng.random(k) * 8, rng.random(k) * 3]
    box = rng.random((num - 4 * k, 3))
    box[np.arange(len(box)), rng.integers(0, 3, len(box))] = rng.integers(0, 2, len(box))
    box = box * [0.8, 0.6, 0.9] + np.c_[rng.random((len(box), 2)).round(1) * 6 + 1, np.zeros(len(box))]
    pts = np.concatenate([floor, *walls, side, box]) + rng.normal(0, 0.005, (num, 3))
    return torch.from_numpy(pts[rng.permutation(num)].astype(np.float32)).unsqueeze(0)


def _status_kib(field: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise KeyError(field)


def peak_memory_mib(fn) -> tuple[object, float | None]:
    """Run fn once; return its result and the peak RSS growth in MiB (None if not measurable)."""
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")  # reset VmHWM to the current RSS
        base = _status_kib("VmRSS")
    except (OSError, KeyError):
        return fn(), None
    result = fn()
    return result, (_status_kib("VmHWM") - base) / 1024.0


def timed(fn, runs: int) -> tuple[object, float]:
    """(result, median ms over ``runs`` calls after a warm-up call; one call if runs == 1)."""
    result, times = None, []
    for _ in range(runs if runs == 1 else runs + 1):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return result, statistics.median(times if runs == 1 else times[1:]) * 1e3


def pin_mmap_threshold(nbytes: int = 128 * 1024) -> None:
    try:
        ctypes.CDLL("libc.so.6").mallopt(-3, nbytes)  # M_MMAP_THRESHOLD
    except OSError:
        pass


def cases(num: int):
    """(name, op(backend)) for one cloud size."""
    xyz = room_cloud(num)
    centers = xyz[0, farthest_point_sample(xyz, 2048)[0]].unsqueeze(0)
    known, feats = xyz[:, :1024], torch.randn(1, 1024, 64, generator=torch.Generator().manual_seed(0))
    return [
        ("fps -> 2048", lambda b: farthest_point_sample(xyz, 2048, backend=b)),
        ("ball query 2048 r0.2 k64", lambda b: ball_query(xyz, centers, 0.2, 64, backend=b)),
        ("3-NN interp 1024->P C64", lambda b: three_interpolate(xyz, known, feats, backend=b)),
    ]


def identical(a, b) -> bool:
    if isinstance(a, tuple):
        return all(torch.equal(u, v) for u, v in zip(a, b))
    return torch.equal(a, b)


def memory_table(sizes: list[int]) -> dict[str, float | None]:
    """Peak MiB per 'name|P|backend', one call each (run in a child process)."""
    pin_mmap_threshold()
    out = {}
    for num in sizes:
        for name, op in cases(num):
            for backend in ("torch", "fast"):
                out[f"{name}|{num}|{backend}"] = peak_memory_mib(lambda: op(backend))[1]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[20000, 40000, 80000])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--memory-only", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.memory_only:
        print(json.dumps(memory_table(args.sizes)))
        return
    child = subprocess.run([sys.executable, __file__, "--memory-only", "--threads", str(args.threads),
                            "--sizes", *map(str, args.sizes)], capture_output=True, text=True)
    mem = json.loads(child.stdout.strip().splitlines()[-1]) if child.returncode == 0 else {}
    fmt = lambda m: "n/a" if m is None else f"{m:.1f}"  # noqa: E731
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s); fast: median of {args.runs} calls "
          "after a warm-up, torch: 1 call; MiB = peak RSS growth (VmHWM) during one call")
    print(f"{'op':<28}{'P':>7} | {'torch ms':>9} {'MiB':>7} | {'fast ms':>8} {'MiB':>7} | identical")
    for num in args.sizes:
        for name, op in cases(num):
            res_t, ms_t = timed(lambda: op("torch"), 1)
            res_f, ms_f = timed(lambda: op("fast"), args.runs)
            mem_t, mem_f = (mem.get(f"{name}|{num}|{b}") for b in ("torch", "fast"))
            print(f"{name:<28}{num:>7} | {ms_t:>9.1f} {fmt(mem_t):>7} | {ms_f:>8.1f} {fmt(mem_f):>7} | "
                  f"{'yes' if identical(res_t, res_f) else 'NO'}")


if __name__ == "__main__":
    main()
