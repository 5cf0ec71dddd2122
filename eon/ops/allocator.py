"""Keep freed memory for reuse on Linux/glibc CPUs: one call, `reuse_freed_memory`.

glibc serves every allocation above its mmap threshold (128 KiB to 32 MiB) with a fresh mmap and
gives it back to the kernel when freed, so each training step page-faults its large temporaries
in again. EON's C_N layers hold G = 4 times the plain layer's temporaries, so it pays most:
bench/allocator_bench.py measured EON-VoteNet's training step (procedural config, one thread)
1418 -> 1107 ms, VoteNet's 415 -> 454 ms, peak RSS +10% (docs/results.md). With mmap off
and the trim threshold high, freed blocks stay in the heap and the next step reuses them; the
process keeps its peak memory instead of returning it between steps.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_MAX = -1, -2, -4  # glibc's mallopt parameters
_done = False


def reuse_freed_memory() -> bool:
    """Tell glibc's malloc to keep freed memory for reuse (see the module docstring); True when
    set (now or before), False where there is no glibc (macOS, Windows, musl: nothing changes) or
    when $EON_SYSTEM_MALLOC=1 asks to leave malloc as it is. `eon` commands and CPU training
    (`eon.train.trainer.Trainer`) call it."""
    global _done
    if _done:
        return True
    if os.environ.get("EON_SYSTEM_MALLOC") == "1" or not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    _done = bool(mallopt(_M_MMAP_MAX, 0) and mallopt(_M_TRIM_THRESHOLD, 2**31 - 1)
                 and mallopt(_M_TOP_PAD, 64 * 2**20))
    return _done
