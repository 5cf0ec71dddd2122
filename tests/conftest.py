"""Shared test set-up: torch threads from $EON_TEST_THREADS (default 1: the suite runs on 2 cores
and more threads only contend). The suite's verdict must not depend on it: run it with 1 and 2.
The learning-health trainings' seed is $EON_LEARNING_HEALTH_SEED (tests/detectors/overfit.py)."""

import os
from pathlib import Path

import pytest
import torch


def _test_threads() -> int:
    value = os.environ.get("EON_TEST_THREADS", "1")
    if not value.isdigit() or int(value) < 1:
        raise pytest.UsageError(f"EON_TEST_THREADS must be an integer >= 1, got {value!r}")
    return int(value)


torch.set_num_threads(_test_threads())

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def real_data_dir() -> Path:
    """The real sample data (../shared/data/real or $EON_REAL_DATA); skips when absent."""
    path = Path(os.environ.get("EON_REAL_DATA", REPO.parent / "shared" / "data" / "real"))
    if not path.is_dir():
        pytest.skip(f"real sample data not found at {path} (set EON_REAL_DATA)")
    return path


@pytest.fixture(scope="session")
def real_sample(real_data_dir):
    """``real_sample(relative)``: the path ``real_data_dir / relative``; skips the test when it is absent."""

    def find(relative: str) -> Path:
        path = real_data_dir / relative
        if not path.exists():
            pytest.skip(f"real sample {path} not found (set EON_REAL_DATA)")
        return path

    return find
