"""Shared test set-up: one torch thread (the suite runs on 2 cores; more threads only contend)."""

import os
from pathlib import Path

import pytest
import torch

torch.set_num_threads(1)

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
