"""`eon.ops.allocator.reuse_freed_memory`: large blocks come from the reusable heap, not mmap."""

import os
import subprocess
import sys

import pytest

from tests.conftest import REPO

# glibc's mallinfo2().hblks: the blocks malloc serves by mmap (given back to the kernel on free)
PROBE = """
import ctypes
import numpy as np
from eon.ops.allocator import reuse_freed_memory

class Info(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]

libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = Info
set_now = reuse_freed_memory()
before = libc.mallinfo2().hblks  # blocks mapped while importing
block = np.ones(16 * 2**20, np.float32)  # 64 MB: above any mmap threshold of glibc's
print(set_now, libc.mallinfo2().hblks - before)
"""


def _probe(env_extra: dict) -> tuple[bool, int]:
    done = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, cwd=REPO,
                          env={**os.environ, **env_extra}, timeout=120, check=True)
    set_now, mmapped = done.stdout.split()[-2:]
    return set_now == "True", int(mmapped)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt is Linux only")
def test_large_blocks_stay_in_the_heap_unless_the_user_opts_out():
    assert _probe({}) == (True, 0)  # the 64 MB block is heap memory, reused after it is freed
    set_now, mmapped = _probe({"EON_SYSTEM_MALLOC": "1"})
    assert not set_now and mmapped == 1  # glibc's default: a fresh mmap
