"""bench/study.py's 'Liu et al. vs EON-Liu et al.' section: ours per class beside the paper's rows, VoteNet on the same budget."""

import argparse
from pathlib import Path

import bench.study as study


def _fake_run(config, seed, epochs, out, overrides=()):
    ap = {c: 0.1 * (i + 1) / 10 + (0.05 if "eon" in config else 0.0) for i, c in enumerate(study.PAPER_COLUMNS)}
    split = {"AP@0.25": ap, "mAP@0.25": 0.3 + (0.05 if "eon" in config else 0.0), "mAP@0.5": 0.1}
    return {"val": split, "unusual": split, "_meta": {"steps": 1980, "train_seconds": 60.0, "seed": seed}}


def test_the_liu_section_puts_the_paper_rows_beside_ours(monkeypatch):
    calls = []
    monkeypatch.setattr(study, "run", lambda *a, **k: calls.append(a[:3]) or _fake_run(*a, **k))
    args = argparse.Namespace(seeds=[0, 1], epochs=66, liu_seeds=None, liu_epochs=None)
    text = study.section_liu(args, Path("unused"))
    assert text.startswith("## Liu et al. vs EON-Liu et al.")
    assert {c for c, _, _ in calls} == {"procedural_group_free", "procedural_eon_group_free",
                                       "procedural_votenet", "procedural_eon_votenet"}
    assert all(epochs == 66 for _, _, epochs in calls) and sorted({s for _, s, _ in calls}) == [0, 1]
    assert "| EON-Liu et al. (paper) | 63.5 | 27.6 | 33.4 | 38.3 | 89.9 | 50.6 | 35.6 | 71.0 | 66.1 | 96.0 | 57.2 |" in text
    assert "| Liu et al. (paper) | 51.1 | 16.5 |" in text
    assert "| EON-Liu et al. (ours, val) | 6.0 ± 0.0 |" in text


def test_the_liu_section_takes_its_own_seeds(monkeypatch):
    calls = []
    monkeypatch.setattr(study, "run", lambda *a, **k: calls.append(a[:3]) or _fake_run(*a, **k))
    text = study.section_liu(argparse.Namespace(seeds=[0, 1, 2], epochs=66, liu_seeds=[0], liu_epochs=24), Path("unused"))
    assert sorted({s for _, s, _ in calls}) == [0] and "seeds [0]" in text
    assert {e for _, _, e in calls} == {24} and "24 epochs" in text  # VoteNet's rows on the Liu budget too
    assert "| VoteNet (paper) | 27.4 |" in text


def test_the_liu_section_reads_the_claims_off_its_own_pair(monkeypatch):
    monkeypatch.setattr(study, "run", _fake_run)
    text = study.section_liu(argparse.Namespace(seeds=[0], epochs=24, liu_seeds=None, liu_epochs=None), Path("unused"))
    assert "- EON-Liu et al. beats Liu et al. (Table 1): mixed here, EON-Liu et al. - Liu et al. = +5.0 mAP@0.25, +0.0 mAP@0.5." in text
    assert "| VoteNet (paper) | 50.4 | 28.3 |" in text and "| Liu et al. (paper) | 52.4 |  |" in text
