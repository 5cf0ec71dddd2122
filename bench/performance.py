"""`make bench`: the performance table, every number measured in this one run.

    python bench/performance.py [--device cpu|cuda] [--threads 2] [--train-threads 1] [--quick]

Sections (each measurement runs in its own child process, so a peak memory is that measurement's):
- ops: FPS (40k -> 2048) and ball query (2048 centres, r 0.2, k 64) on a room-like 40k cloud:
  ours (the default backend) beside the best CPU library installed (fpsample; SciPy's cKDTree,
  which only finds the neighbours, ours also orders and pads them), and whether the indices are
  identical to our reference semantics.
- inference: the full-size detectors (scan2cad_* configs: VoteNet's KPConv backbone, 256
  proposals; Liu et al.'s PointNet++, 256 queries, 6 decoder layers) on a 40k-point procedural
  room, batch 1, median of 3 after a warm-up, with their parameter counts; PointRCNN pairs on a
  procedural street at the kitti_* configs' size; EON / plain ratio.
- training step: forward + loss + backward + Adam on the procedural / street configs at their
  batch size (what `make demo` and the study train), median of 3 after a warm-up; ratio.
- profile (CPU): the ops that take a training step's time, VoteNet beside EON-VoteNet.
- scaling: EON-VoteNet and VoteNet inference time and peak memory at 20k-160k points, with the
  fitted exponent of time ~ P^a (least squares on logs).

Peak memory: the child's peak RSS (CPU; includes the model and the interpreter) or
torch.cuda.max_memory_allocated (GPU); "working" is the peak's growth during inference, above what
the process held once the model and the scene were built (the memory exponent is fitted to it). Timings on a shared machine vary by 10-30% from run to run;
compare ratios within one run. Targets (issue 13): EON/plain inference <= 1.3, training <= 1.5,
scaling exponent <= 1.1, 40k inference peak <= 1.5 GB.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

# (plain, config, EON, config, points, timed runs or None for --runs)
INFERENCE_PAIRS = [("VoteNet", "scan2cad_votenet", "EON-VoteNet", "scan2cad_eon_votenet", 40000, None),
                   ("Liu et al.", "scan2cad_group_free", "EON-Liu et al.", "scan2cad_eon_group_free", 40000, None),
                   ("PointRCNN", "kitti_pointrcnn", "EON-PointRCNN", "kitti_eon_pointrcnn", 16384, None)]
TRAINING_PAIRS = [("VoteNet", "procedural_votenet", "EON-VoteNet", "procedural_eon_votenet"),
                  ("Liu et al.", "procedural_group_free", "EON-Liu et al.", "procedural_eon_group_free"),
                  ("PointRCNN", "street_pointrcnn", "EON-PointRCNN", "street_eon_pointrcnn")]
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


def _config(name: str, points: int | None, train: bool):
    from eon.experiment import load_experiment

    outdoor = name.startswith(OUTDOOR)
    overrides = [] if train else [f"data.dataset={'procedural_street' if outdoor else 'procedural'}", "data.root=null"]
    if points:
        overrides.append(f"data.num_points={points}")
    return load_experiment(name, overrides)


def child_inference(spec: dict) -> dict:
    import torch

    from eon.data.collate import collate_scenes
    from eon.experiment import build_dataset, build_model
    from eon.nn import count_parameters
    from eon.train.trainer import SeededScenes

    device = torch.device(spec["device"])
    config = _config(spec["config"], spec["points"], train=False)
    torch.manual_seed(0)
    detector = build_model(config)[0].eval().to(device)
    params = count_parameters(detector)
    scene = SeededScenes(build_dataset(config.data, "val", train=False), 0, 0)[0]
    batch = collate_scenes([scene], config.data.max_objects).to(device)
    before = _peak_mb(device)
    with torch.no_grad():
        ms = _median_ms(lambda: detector(batch.clone()), device, spec["runs"])
    peak = _peak_mb(device)
    return {"ms": ms, "peak_mb": peak, "working_mb": peak - before, "points": int(batch["points"].shape[1]),
            "params_m": params / 1e6}


def child_training(spec: dict) -> dict:
    import torch

    from eon.experiment import build_dataset, build_model
    from eon.pipeline import make_collate
    from eon.train.trainer import ModelWithLoss, SeededScenes

    device = torch.device(spec["device"])
    config = _config(spec["config"], None, train=True)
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

    ms = _median_ms(step, device, spec["runs"])
    return {"ms": ms, "peak_mb": _peak_mb(device), "batch": size, "scenes_per_s": 1000 * size / ms}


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


CHILDREN = {"inference": child_inference, "training": child_training, "ops": child_ops, "profile": child_profile}


def measure(kind: str, threads: int, **spec) -> dict:
    """Run one measurement in a child process (its own peak memory); {} with 'error' on failure."""
    command = [sys.executable, __file__, "--child", json.dumps({"kind": kind, "threads": threads, **spec})]
    done = subprocess.run(command, capture_output=True, text=True, cwd=REPO)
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


def _ratio(eon: dict, plain: dict) -> str:
    return "-" if "error" in eon or "error" in plain else f"{eon['ms'] / plain['ms']:.2f}"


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

        spec = json.loads(args.child)
        torch.set_num_threads(spec["threads"])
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

    lines += ["### Inference, batch 1", "", "| detector | params | points | ms | peak MB | EON / plain |",
              "|---|---|---|---|---|---|"]
    for plain_name, plain_cfg, eon_name, eon_cfg, points, runs in INFERENCE_PAIRS:
        runs = runs or args.runs
        plain = measure("inference", args.threads, config=plain_cfg, points=points, runs=runs, device=args.device)
        eon = measure("inference", args.threads, config=eon_cfg, points=points, runs=runs, device=args.device)
        lines.append(f"| {plain_name} ({plain_cfg}) | {_cell(plain, 'params_m', '{:.2f}M')} | {points} | "
                     f"{_cell(plain, 'ms')} | {_cell(plain, 'peak_mb')} | |")
        lines.append(f"| {eon_name} ({eon_cfg}) | {_cell(eon, 'params_m', '{:.2f}M')} | {points} | {_cell(eon, 'ms')} | "
                     f"{_cell(eon, 'peak_mb')} | {_ratio(eon, plain)} |")
        print("\n".join(lines[-2:]), flush=True)
    lines.append("")

    lines += ["### Training step", "", "| detector | batch | ms | scenes/s | peak MB | EON / plain |", "|---|---|---|---|---|---|"]
    for plain_name, plain_cfg, eon_name, eon_cfg in TRAINING_PAIRS:
        plain = measure("training", args.train_threads, config=plain_cfg, runs=args.runs, device=args.device)
        eon = measure("training", args.train_threads, config=eon_cfg, runs=args.runs, device=args.device)
        for name, cfg, res, ratio in ((plain_name, plain_cfg, plain, ""), (eon_name, eon_cfg, eon, _ratio(eon, plain))):
            lines.append(f"| {name} ({cfg}) | {res.get('batch', '-')} | {_cell(res, 'ms')} | "
                         f"{_cell(res, 'scenes_per_s', '{:.1f}')} | {_cell(res, 'peak_mb')} | {ratio} |")
        print("\n".join(lines[-2:]), flush=True)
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
        results = [measure("inference", args.threads, config=cfg, points=p, runs=1, device=args.device) for p in points]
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
