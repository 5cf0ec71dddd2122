"""Where a training step's forward time goes, module by module (torch.profiler, one thread).

    python bench/module_profile.py procedural_eon_group_free procedural_group_free

For each config: the median of 3 timed training steps (forward + loss + backward + Adam, after
two warm-ups), then one profiled step with every module of the graph (to depth 4) wrapped in a
``record_function``; prints the modules' forward times (inclusive), largest first. Backward
time is not attributed to modules by the profiler: the step time minus the graph's forward is it.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def profile_config(name: str, top: int) -> None:
    import torch
    from torch.profiler import ProfilerActivity, profile, record_function

    from bench.performance import _config, _training_step

    step, detector, _ = _training_step(_config(name, None, train=True), torch.device("cpu"))

    def wrap(module, label):
        forward = module.forward

        def recorded(*args, **kwargs):
            with record_function(label):
                return forward(*args, **kwargs)

        module.forward = recorded

    for path, module in detector.named_modules():
        if path and path.count(".") <= 4 and not isinstance(module, torch.nn.ModuleList):
            wrap(module, "M:" + path)
    step()
    step()
    times = []
    for _ in range(3):
        start = time.perf_counter()
        step()
        times.append(1000 * (time.perf_counter() - start))
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        step()
    events = sorted((e for e in prof.key_averages() if e.key.startswith("M:")), key=lambda e: -e.cpu_time_total)
    print(f"## {name}: training step {statistics.median(times):.0f} ms (median of 3); forward by module:")
    for event in events[:top]:
        print(f"{event.cpu_time_total / 1000:8.1f} ms  {event.key[2:]}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("configs", nargs="+")
    parser.add_argument("--top", type=int, default=12)
    args = parser.parse_args(argv)
    import torch

    from eon.ops.allocator import reuse_freed_memory

    reuse_freed_memory()
    torch.set_num_threads(1)
    for name in args.configs:
        profile_config(name, args.top)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(REPO))
    raise SystemExit(main())
