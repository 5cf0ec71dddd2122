"""`eon demo --quick`: both models train in parallel processes, are evaluated and compared."""

import json

from eon.demo import run_demo


def test_quick_demo_trains_both_compares_and_records(tmp_path, capsys):
    results = run_demo(tmp_path, quick=True)
    out = capsys.readouterr().out
    assert set(results) == {"VoteNet", "EON-VoteNet"}
    for method in results.values():
        assert set(method) == {"val", "unusual"}
        assert 0.0 <= method["val"]["mAP@0.25"] <= 1.0
    assert "procedural val split, AP@0.25" in out and "mAP summary" in out
    assert "val mAP@0.25 targets: VoteNet" in out and "vs target 45" in out
    # the trained EON model keeps the contract exactly, the trained VoteNet does not
    lines = {line.split()[0]: line for line in out.splitlines() if "worst box deviation" in line}
    assert "(exact)" in lines["EON-VoteNet"] and "(not equivariant)" in lines["VoteNet"], lines
    assert (tmp_path / "demo.rrd").stat().st_size > 10_000
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["EON-VoteNet"]["val"]["mAP@0.25"] == results["EON-VoteNet"]["val"]["mAP@0.25"]
    # running it again resumes the finished runs instead of training them anew
    checkpoint = tmp_path / "demo_votenet" / "checkpoints" / "last.pt"
    written = checkpoint.stat().st_mtime_ns
    run_demo(tmp_path, quick=True)
    assert checkpoint.stat().st_mtime_ns == written
