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


def test_the_verdict_reads_each_claim_seed_by_seed():
    def result(val, unusual):
        return {"val": {"mAP@0.25": val, "mAP@0.5": val / 2}, "unusual": {"mAP@0.25": unusual, "mAP@0.5": unusual / 2}}

    runs = {"VoteNet": [result(0.70, 0.50), result(0.72, 0.60)],
            "EON-VoteNet": [result(0.85, 0.58), result(0.85, 0.56)]}
    text = study.main_verdict(runs, 2)
    assert "mean over 2 seeds" in text
    assert ("- EON-VoteNet beats VoteNet (Table 1): holds here, EON-VoteNet - VoteNet = +14.0 mAP@0.25, +7.0 mAP@0.5. "
            "Seed by seed (mAP@0.25): +15.0, +13.0: EON-VoteNet ahead in every seed.") in text
    assert "= +2.0 mAP@0.25, +1.0 mAP@0.5. Seed by seed (mAP@0.25): +8.0, -4.0: EON-VoteNet ahead in 1 of 2 seeds." in text
    one_seed = study.main_verdict({m: r[:1] for m, r in runs.items()}, 1)
    assert "one seed: differences of a few points are within seed noise" in one_seed and "Seed by seed" not in one_seed
