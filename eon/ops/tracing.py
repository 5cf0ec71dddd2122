"""What changes while torch.export (or torch.compile) traces the code: `tracing` and `scan_steps`."""

from __future__ import annotations

import torch


def tracing() -> bool:
    """True while torch.export or torch.compile traces the code: the ops take their torch path (no
    numpy), and checks that read tensor values (finite coordinates, indices in range) are skipped."""
    return torch.compiler.is_compiling()


def scan_steps(step, carry, xs):
    """Fold ``step(carry, x) -> (carry, y)`` over the rows of ``xs`` (a tensor [T,...] or a tuple
    of them) -> (last carry, the ys stacked [T,...]).

    A Python loop eagerly; torch's scan operator while `tracing`, so an exported program holds one
    traced step instead of T copies (FPS of 1024 points, greedy NMS)."""
    if tracing():
        from torch._higher_order_ops.scan import scan

        return scan(step, carry, xs)
    rows = list(zip(*xs)) if isinstance(xs, tuple) else list(xs)
    ys = []
    for x in rows:
        carry, y = step(carry, x)
        ys.append(y)
    return carry, torch.stack(ys)
