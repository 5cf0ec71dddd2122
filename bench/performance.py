"""`make bench`: the performance table, every number measured in this one run.

    python bench/performance.py [--device cpu|cuda] [--threads 2] [--train-threads 1] [--quick]

Sections (each measurement runs in its own child process, so a peak memory is that measurement's):
- ops: FPS (40k -> 2048) and ball query (2048 centres, r 0.2, k 64) on a room-like 40k cloud:
  ours (the default backend) beside the best CPU library installed (fpsample; SciPy's cKDTree,
  which only finds the neighbours, ours also orders and pads them), and whether the indices are
  identical to our reference semantics.
- inference: the full-size detectors (scan2cad_* configs: VoteNet's KPConv backbone, 256
  proposals; Liu et al.'s PointNet++, 256 queries, 6 decoder layers) on a 40k-point procedural
  room, batch 1, with their parameter counts; PointRCNN pairs on a procedural street at the
  kitti_* configs' size. Each group (a plain detector, its EON variant, the sparse KPConv path)
  is built in one process and timed interleaved (A B C A B C ...), median of --runs after a
  warm-up, so a machine whose speed swings slows every row alike; EON / plain divides by the
  group's first row (the plain detector, dense KPConv). FLOPs of one call by torch's
  FlopCounterMode (matmuls and convolutions only: the sparse KPConv's compiled sum is not
  counted) and the achieved GFLOP/s, beside the machine's matmul rate at the top.
- training step: forward + loss + backward + Adam on the procedural / street configs at their
  batch size (what `make demo` and the study train), grouped and timed the same way.
- profile (CPU): the ops that take a training step's time, VoteNet beside EON-VoteNet.
- scaling: EON-VoteNet and VoteNet inference time and peak memory at 20k-160k points, with the
  fitted exponent of time ~ P^a (least squares on logs).

Peak memory (scaling section): the child's peak RSS (CPU; includes the model and the interpreter)
or torch.cuda.max_memory_allocated (GPU); "working" is the peak's growth during inference, above
what the process held once the model and the scene were built (the memory exponent is fitted to it). Timings on a shared machine vary by 10-30% from run to run;
compare ratios within one run. Every child keeps freed memory for reuse as `eon` commands do
(`eon.ops.allocator`); `EON_SYSTEM_MALLOC=1 python bench/performance.py` measures glibc's default.
Targets (issue 25): EON/plain training step <= 1.5 (EON-Liu <= 2.5, EON-PointRCNN <= 2.0),
inference <= 1.1 at 40k points.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

# Groups timed interleaved in one process (A B C A B C ...): rows (label, config, overrides); the
# first row of a group is the plain detector its EON / plain ratios divide by.
SPARSE = ["model.kpconv.impl=sparse"]
INFERENCE_GROUPS = [
    (40000, [("VoteNet", "scan2cad_votenet", []), ("EON-VoteNet", "scan2cad_eon_votenet", []),
             ("EON-VoteNet, sparse KPConv", "scan2cad_eon_votenet", SPARSE),
             ("VoteNet, sparse KPConv", "scan2cad_votenet", SPARSE)]),
    (40000, [("Liu et al.", "scan2cad_group_free", []), ("EON-Liu et al.", "scan2cad_eon_group_free", [])]),
    (16384, [("PointRCNN", "kitti_pointrcnn", []), ("EON-PointRCNN", "kitti_eon_pointrcnn", [])]),
]
TRAINING_GROUPS = [
    [("VoteNet", "procedural_votenet", []), ("EON-VoteNet", "procedural_eon_votenet", []),
     ("EON-VoteNet, sparse KPConv", "procedural_eon_votenet", SPARSE),
     ("VoteNet, sparse KPConv", "procedural_votenet", SPARSE)],
    [("Liu et al.", "procedural_group_free", []), ("EON-Liu et al.", "procedural_eon_group_free", [])],
    [("PointRCNN", "street_pointrcnn", []), ("EON-PointRCNN", "street_eon_pointrcnn", [])],
]
SCALING_POINTS = [20000, 40000, 80000, 160000]
OUTDOOR = ("kitti", "street")
BLOCK_START, BLOCK_END = "<!-- make bench: start -->", "<!-- make bench: end -->"
PAPER_GPU_MS = {"VoteNet": 85.3, "EON-VoteNet": 92.8}  # the paper's inference times on a TitanRTX


def bench_block(text: str) -> str | None:
    """The `make bench` section of a results file (markers included), or None."""
    start, end = text.find(BLOCK_START), text.find(BLOCK_END)
    return text[start:end + len(BLOCK_END)] if 0 <= start < end else None


def replace_block(text: str, block: str) -> str:
    """``text`` with its `make bench` section replaced by ``block`` (appended when it has none)."""
    old = bench_block(text)
    return text.replace(old, block) if old else text.rstrip("\n") + "\n\n" + block + "\n"


def _sync(device):
    import torch

    if device.type == "cuda":
        torch.cuda.synchronize()


def _peak_mb(device) -> float:
    import torch

    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB


def _median_ms(fn, device, runs: int) -> float:
    fn()  # warm-up
    _sync(device)
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        _sync(device)
        times.append(time.perf_counter() - start)
    return 1000 * statistics.median(times)


def _config(name: str, points: int | None, train: bool, extra=()):
    from eon.experiment import load_experiment

    outdoor = name.startswith(OUTDOOR)
    overrides = [*extra] if train else [f"data.dataset={'procedural_street' if outdoor else 'procedural'}",
                                        "data.root=null", *extra]
    if points:
        overrides.append(f"data.num_points={points}")
    return load_experiment(name, overrides)


def child_inference(spec: dict) -> dict:
    """One detector's inference time, peak and working memory (the scaling section)."""
    import torch

    device = torch.device(spec["device"])
    config = _config(spec["config"], spec["points"], train=False)
    infer, detector, _ = _inference_step(config, device)
    before = _peak_mb(device)
    ms = _median_ms(infer, device, spec["runs"])
    peak = _peak_mb(device)
    return {"ms": ms, "peak_mb": peak, "working_mb": peak - before, "points": config.data.num_points}


def _inference_step(config, device):
    """(a call running one inference, batch size) of ``config`` on one procedural scene."""
    import torch

    from eon.data.collate import collate_scenes
    from eon.experiment import build_dataset, build_model
    from eon.train.trainer import SeededScenes

    torch.manual_seed(0)
    detector = build_model(config)[0].eval().to(device)
    scene = SeededScenes(build_dataset(config.data, "val", train=False), 0, 0)[0]
    batch = collate_scenes([scene], config.data.max_objects).to(device)

    def infer():
        with torch.no_grad():
            detector(batch.clone())

    return infer, detector, 1


def _training_step(config, device):
    """(a call running one training step: forward + loss + backward + Adam, the model, batch size)."""
    import torch

    from eon.experiment import build_dataset, build_model
    from eon.pipeline import make_collate
    from eon.train.trainer import ModelWithLoss, SeededScenes

    torch.manual_seed(0)
    detector, loss = build_model(config)
    detector.train().to(device)
    dataset = SeededScenes(build_dataset(config.data, "train", train=True), 0, 0)
    size = config.train.batch_size
    batch = make_collate(config.data.max_objects)([dataset[i] for i in range(size)]).to(device)
    model = ModelWithLoss(detector, loss.to(device))
    optimiser = torch.optim.Adam(detector.parameters(), lr=1e-3)

    def step():
        losses = model(batch.clone())
        optimiser.zero_grad()
        losses["total"].backward()
        optimiser.step()

    return step, detector, size


def child_group(spec: dict) -> dict:
    """Rows of one group timed interleaved (A B C A B C ...), median of ``runs`` each, with the
    FLOPs of one call (torch's FlopCounterMode: matmuls and convolutions; a compiled kernel such as
    the sparse KPConv sum is not counted) and the achieved GFLOP/s."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from eon.nn import count_parameters

    device = torch.device(spec["device"])
    make = _training_step if spec["train"] else _inference_step
    rows = []
    for label, name, extra in spec["rows"]:
        config = _config(name, spec.get("points"), spec["train"], extra)
        call, model, batch = make(config, device)
        call()  # warm-up (numba compiles its kernels here)
        with FlopCounterMode(display=False) as counter:
            call()
        rows.append({"label": label, "config": name, "call": call, "batch": batch, "times": [],
                     "params_m": count_parameters(model) / 1e6, "gflop": counter.get_total_flops() / 1e9})
    for _ in range(spec["runs"]):
        for row in rows:
            _sync(device)
            start = time.perf_counter()
            row["call"]()
            _sync(device)
            row["times"].append(time.perf_counter() - start)
    out = []
    for row in rows:
        ms = 1000 * statistics.median(row["times"])
        out.append({"label": row["label"], "config": row["config"], "ms": ms, "batch": row["batch"],
                    "params_m": row["params_m"], "gflop": row["gflop"], "gflops": row["gflop"] / (ms / 1000),
                    "spread": [1000 * min(row["times"]), 1000 * max(row["times"])]})
    return {"rows": out, "peak_mb": _peak_mb(device)}


def child_matmul(spec: dict) -> dict:
    """The machine's float32 matmul rate at this thread count: GFLOP/s of a 2048^2 product, median of 5."""
    import torch

    a, b = torch.randn(2048, 2048), torch.randn(2048, 2048)
    ms = _median_ms(lambda: a @ b, torch.device("cpu"), 5)
    return {"gflops": 2 * 2048 ** 3 / (ms / 1000) / 1e9}


def child_ops(spec: dict) -> dict:
    import numpy as np
    import torch

    from bench.ops_bench import room_cloud
    from eon.ops import ball_query, farthest_point_sample

    xyz = room_cloud(spec["points"])
    out = {}
    ours = farthest_point_sample(xyz, 2048)
    out["fps_ours_ms"] = _median_ms(lambda: farthest_point_sample(xyz, 2048), torch.device("cpu"), spec["runs"])
    centers = xyz[0, ours[0]].unsqueeze(0)
    out["bq_ours_ms"] = _median_ms(lambda: ball_query(xyz, centers, 0.2, 64), torch.device("cpu"), spec["runs"])
    pts = xyz[0].numpy()
    try:
        import fpsample

        picks = fpsample.bucket_fps_kdline_sampling(pts, 2048, h=7, start_idx=0)
        out["fps_lib"] = "fpsample (bucket kd-line, h=7)"
        out["fps_lib_ms"] = _median_ms(lambda: fpsample.bucket_fps_kdline_sampling(pts, 2048, h=7, start_idx=0),
                                       torch.device("cpu"), spec["runs"])
        out["fps_lib_identical"] = bool(np.array_equal(np.sort(picks), np.sort(ours[0].numpy())))
    except ImportError:
        out["fps_lib"] = "fpsample not installed"
    from scipy.spatial import cKDTree

    ctr = centers[0].numpy()

    def tree_query():
        cKDTree(pts).query_ball_point(ctr, 0.2)

    out["bq_lib"] = "scipy cKDTree (build + query_ball_point)"
    out["bq_lib_ms"] = _median_ms(tree_query, torch.device("cpu"), spec["runs"])
    torch_idx = farthest_point_sample(xyz, 2048, backend="torch")
    out["fps_ours_identical"] = bool(torch.equal(torch_idx, ours))
    return out


def child_profile(spec: dict) -> dict:
    """Where one training step's time goes: the top ops by self CPU time, with their input shapes."""
    import torch
    from torch.profiler import ProfilerActivity, profile

    from eon.experiment import build_dataset, build_model
    from eon.pipeline import make_collate
    from eon.train.trainer import ModelWithLoss, SeededScenes

    config = _config(spec["config"], None, train=True)
    torch.manual_seed(0)
    detector, loss = build_model(config)
    detector.train()
    dataset = SeededScenes(build_dataset(config.data, "train", train=True), 0, 0)
    batch = make_collate(config.data.max_objects)([dataset[i] for i in range(config.train.batch_size)])
    model = ModelWithLoss(detector, loss)
    model(batch.clone())["total"].backward()  # warm-up
    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        model(batch.clone())["total"].backward()
    events = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in events)
    by_op = sorted(events, key=lambda e: -e.self_cpu_time_total)[: spec.get("top", 8)]
    shaped = sorted(prof.key_averages(group_by_input_shape=True), key=lambda e: -e.self_cpu_time_total)[:5]
    return {"total_ms": total / 1000,
            "ops": [[e.key, e.self_cpu_time_total / 1000, 100 * e.self_cpu_time_total / total] for e in by_op],
            "shapes": [[e.key, e.self_cpu_time_total / 1000, str(e.input_shapes)[:90]] for e in shaped]}


CHILDREN = {"inference": child_inference, "group": child_group, "matmul": child_matmul, "ops": child_ops,
            "profile": child_profile}


def measure(kind: str, threads: int, env: dict | None = None, **spec) -> dict:
    """Run one measurement in a child process (its own peak memory; ``env`` added to its
    environment); {} with 'error' on failure."""
    command = [sys.executable, __file__, "--child", json.dumps({"kind": kind, "threads": threads, **spec})]
    done = subprocess.run(command, capture_output=True, text=True, cwd=REPO,
                          env=None if env is None else {**os.environ, **env})
    if done.returncode != 0:
        return {"error": (done.stderr.strip().splitlines() or ["failed"])[-1]}
    return json.loads(done.stdout.strip().splitlines()[-1])


def fit_exponent(points: list[int], values: list[float]) -> float:
    """a of values ~ points^a, least squares on logs."""
    xs, ys = [math.log(p) for p in points], [math.log(v) for v in values]
    mx, my = statistics.fmean(xs), statistics.fmean(ys)
    return sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sum((x - mx) ** 2 for x in xs)


def _cell(result: dict, key: str, fmt: str = "{:.0f}") -> str:
    return result["error"][:40] if "error" in result else fmt.format(result[key])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=2, help="torch threads for ops and inference")
    parser.add_argument("--train-threads", type=int, default=1, help="torch threads for training steps (as the demo)")
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="fewer points in the scaling section (20k-80k)")
    parser.add_argument("--results", type=Path, help="also write the table into this file's speed section "
                        "(docs/results.md), replacing the one there")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        import torch

        from eon.ops.allocator import reuse_freed_memory

        spec = json.loads(args.child)
        torch.set_num_threads(spec["threads"])
        reuse_freed_memory()  # as `eon` commands do (EON_SYSTEM_MALLOC=1 leaves malloc alone)
        print(json.dumps(CHILDREN[spec["kind"]](spec)))
        return 0
    import torch

    command = " ".join(["python bench/performance.py", *(argv if argv is not None else sys.argv[1:])])
    device = torch.cuda.get_device_name() if args.device == "cuda" else f"CPU, {torch.get_num_threads()} cores visible"
    lines = [f"## Speed and memory (`{command}`)", "",
             f"{args.device} ({device}); {args.threads} thread(s) for ops and inference, {args.train_threads} for training; "
             f"median of {args.runs} after a warm-up. The paper's inference times on a TitanRTX: VoteNet "
             f"{PAPER_GPU_MS['VoteNet']} ms, EON-VoteNet {PAPER_GPU_MS['EON-VoteNet']} ms (ratio "
             f"{PAPER_GPU_MS['EON-VoteNet'] / PAPER_GPU_MS['VoteNet']:.2f}).", ""]

    if args.device == "cpu":
        for threads in sorted({1, args.threads, args.train_threads}):
            peak = measure("matmul", threads)
            lines.append(f"Matmul peak at {threads} thread(s) (float32, 2048^2): "
                         f"{peak.get('gflops', float('nan')):.0f} GFLOP/s.")
        lines.append("")
        ops = measure("ops", args.threads, points=40000, runs=args.runs, device="cpu")
        lines += ["### Point ops on a 40k-point room", "", "| op | ours ms | library | library ms | identical to ours |",
                  "|---|---|---|---|---|"]
        if "error" in ops:
            lines.append(f"| ops | {ops['error']} | | | |")
        else:
            lines.append(f"| FPS 40k -> 2048 | {ops['fps_ours_ms']:.1f} | {ops['fps_lib']} | "
                         f"{ops.get('fps_lib_ms', float('nan')):.1f} | {ops.get('fps_lib_identical', '-')} "
                         f"(ours = torch reference: {ops['fps_ours_identical']}) |")
            lines.append(f"| ball query 2048 x k64, r 0.2 | {ops['bq_ours_ms']:.1f} | {ops['bq_lib']} | "
                         f"{ops['bq_lib_ms']:.1f} | - (finds, does not order) |")
        lines.append("")
        print("\n".join(lines[-8:]), flush=True)

    for title, groups, threads, train in (("Inference, batch 1", INFERENCE_GROUPS, args.threads, False),
                                          ("Training step", [(None, g) for g in TRAINING_GROUPS], args.train_threads, True)):
        lines += [f"### {title} ({threads} thread(s); each group timed interleaved in one process, median of {args.runs})", "",
                  "| detector (config) | params | points | batch | ms (min-max) | GFLOP | GFLOP/s | EON / plain |",
                  "|---|---|---|---|---|---|---|---|"]
        for points, rows in groups:
            result = measure("group", threads, rows=rows, points=points, runs=args.runs, device=args.device, train=train)
            if "error" in result:
                lines.append(f"| {rows[0][0]} ... | {result['error'][:60]} | | | | | | |")
                continue
            plain = result["rows"][0]
            for row in result["rows"]:
                ratio = "" if row is plain or not row["label"].startswith("EON") else f"{row['ms'] / plain['ms']:.2f}"
                lines.append(f"| {row['label']} ({row['config']}) | {row['params_m']:.2f}M | {points or '-'} | {row['batch']} | "
                             f"{row['ms']:.0f} ({row['spread'][0]:.0f}-{row['spread'][1]:.0f}) | {row['gflop']:.1f} | "
                             f"{row['gflops']:.1f} | {ratio} |")
            print("\n".join(lines[-len(rows):]), flush=True)
        lines.append("")

    if args.device == "cpu":
        lines += ["### Where a training step's time goes (torch.profiler, forward + backward, self CPU time)", ""]
        for name, cfg in (("VoteNet", "procedural_votenet"), ("EON-VoteNet", "procedural_eon_votenet")):
            prof = measure("profile", args.train_threads, config=cfg, device="cpu")
            if "error" in prof:
                lines += [f"{name}: {prof['error']}", ""]
                continue
            lines += [f"{name} ({cfg}), {prof['total_ms']:.0f} ms profiled: " + ", ".join(
                f"{op} {ms:.0f} ms ({share:.0f}%)" for op, ms, share in prof["ops"]) + ".", "",
                "Largest by input shape: " + "; ".join(f"{op} {ms:.0f} ms {shape}" for op, ms, shape in prof["shapes"]),
                ""]
        print("\n".join(lines[-6:]), flush=True)

    points = SCALING_POINTS[:3] if args.quick else SCALING_POINTS
    lines += ["### Scaling of inference with the number of points (scan2cad configs, batch 1)", "",
              "| detector | " + " | ".join(f"{p // 1000}k: ms / working MB" for p in points) + " | exponent: time | memory |",
              "|---|" + "---|" * (len(points) + 2)]
    for name, cfg in (("VoteNet", "scan2cad_votenet"), ("EON-VoteNet", "scan2cad_eon_votenet")):
        results = [measure("inference", args.threads, config=cfg, points=p, runs=args.runs, device=args.device)
                   for p in points]
        cells = [f"{r['ms']:.0f} / {r['working_mb']:.0f}" if "error" not in r else r["error"][:30] for r in results]
        ok = all("error" not in r for r in results)
        time_exp = f"{fit_exponent(points, [r['ms'] for r in results]):.2f}" if ok else "-"
        mem_exp = f"{fit_exponent(points, [max(r['working_mb'], 1.0) for r in results]):.2f}" if ok else "-"
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {time_exp} | {mem_exp} |")
        print(lines[-1], flush=True)
    lines.append("")
    table = "\n".join(lines)
    print("\n" + table)
    if args.results:
        old = args.results.read_text() if args.results.exists() else ""
        args.results.write_text(replace_block(old, f"{BLOCK_START}\n{table}\n{BLOCK_END}"))
        print(f"[bench] wrote the speed section of {args.results}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
