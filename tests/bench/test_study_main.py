"""bench/study.py's main comparison: the order its runs are trained in."""

import argparse
from pathlib import Path

import pytest

import bench.study as study


def test_the_main_comparison_trains_pair_by_pair(monkeypatch):
    calls = []

    def stop_after_three(config, seed, epochs, out, overrides=()):
        calls.append((config, seed))
        if len(calls) == 3:
            raise study.NotRun("cut short")
        return {"val": {}, "unusual": {}, "_meta": {"steps": 1980, "train_seconds": 60.0, "seed": seed}}

    monkeypatch.setattr(study, "run", stop_after_three)
    with pytest.raises(study.NotRun):
        study.section_main(argparse.Namespace(seeds=[0, 1, 2], epochs=66), Path("unused"))
    assert calls == [("procedural_votenet", 0), ("procedural_eon_votenet", 0), ("procedural_votenet", 1)]
