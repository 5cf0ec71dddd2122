"""`eon.ops.allocator.reuse_freed_memory`: glibc keeps freed memory, opt-out by environment."""

import subprocess
import sys

import pytest

from tests.conftest import REPO

PROBE = "from eon.ops.allocator import reuse_freed_memory; print(reuse_freed_memory())"


def _probe(env_extra):
    import os

    env = {**os.environ, **env_extra}
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, cwd=REPO, env=env,
                         timeout=120, check=True).stdout.split()
    return out[-1] == "True"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt is Linux only")
def test_reuse_is_set_on_linux_and_left_alone_when_asked():
    assert _probe({}) is True
    assert _probe({"EON_SYSTEM_MALLOC": "1"}) is False


def test_a_second_call_is_a_no_op():
    from eon.ops.allocator import reuse_freed_memory

    first = reuse_freed_memory()
    assert reuse_freed_memory() is first
