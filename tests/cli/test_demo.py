"""`eon demo --quick`: both models train (one after the other), are evaluated and compared."""

import json
import re
import statistics

import pytest

from eon.demo import DEMO_TARGETS, run_demo

METHODS = ("VoteNet", "EON-VoteNet")
SPLITS, THRESHOLDS = ("val", "unusual"), ("0.25", "0.5")
EQUIVARIANCE_TOLERANCE = 1e-4  # eon.verify's default, the one `eon demo` checks with


def cell(value) -> str:
    """How the demo prints an AP in its tables: percent, one decimal, "-" without ground truth."""
    return "-" if value is None else f"{100 * value:.1f}"


def table(out: str, split: str, threshold: str) -> dict[str, dict[str, str]]:
    """{method: {column: printed cell}} of the demo's table for ``split`` at ``threshold``."""
    lines = out.splitlines()
    start = lines.index(f"procedural {split} split, AP@{threshold} (percent)")
    header = lines[start + 1]
    assert header.startswith(f"Method (AP@{threshold})"), header
    columns = header[len(f"Method (AP@{threshold})"):].split()
    rows = {}
    for line in lines[start + 3:start + 3 + len(METHODS)]:
        method, *cells = line.split()
        assert len(cells) == len(columns), line
        rows[method] = dict(zip(columns, cells))
    return rows


@pytest.mark.slow
def test_quick_demo_trains_both_compares_and_records(tmp_path, capsys):
    results = run_demo(tmp_path, quick=True)
    out = capsys.readouterr().out
    assert set(results) == set(METHODS)
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved == results  # what it returns is what it writes

    for method in METHODS:
        assert set(saved[method]) == set(SPLITS)
        for split in SPLITS:
            r = saved[method][split]
            for t in THRESHOLDS:
                aps = r[f"AP@{t}"]
                assert all(v is None or 0.0 <= v <= 1.0 for v in aps.values()), (method, split, t, aps)
                defined = [v for v in aps.values() if v is not None]
                assert defined and r[f"mAP@{t}"] == pytest.approx(statistics.mean(defined)), (method, split, t)

    # every table shows the written numbers, for every class and the mAP
    for split in SPLITS:
        for t in THRESHOLDS:
            rows = table(out, split, t)
            assert list(rows) == list(METHODS), (split, t)
            for method in METHODS:
                r = saved[method][split]
                expected = {name: cell(v) for name, v in r[f"AP@{t}"].items()} | {"mAP": cell(r[f"mAP@{t}"])}
                assert rows[method] == expected, (method, split, t)

    # the summary lines: each split's mAP at both thresholds, per method
    assert "mAP summary (percent):" in out
    for split in SPLITS:
        (line,) = [x for x in out.splitlines() if x.split()[:1] == [split] and "@0.25 /" in x]
        got = re.findall(r"(\S+) +(\S+) @0\.25 / +(\S+) @0\.5", line)
        assert got == [(m, cell(saved[m][split]["mAP@0.25"]), cell(saved[m][split]["mAP@0.5"])) for m in METHODS], line

    # the targets line: each model's val mAP@0.25 against its target, and the verdict that follows
    assert DEMO_TARGETS == {"VoteNet": 25.0, "EON-VoteNet": 45.0}
    (line,) = [x for x in out.splitlines() if x.startswith("val mAP@0.25 targets: ")]
    got = re.findall(r"(\S+) (\S+) vs target (\S+) \((met|NOT met)\)", line)
    expected = []
    for m in METHODS:
        value = saved[m]["val"]["mAP@0.25"]
        verdict = "met" if 100 * value >= DEMO_TARGETS[m] else "NOT met"
        expected.append((m, cell(value), f"{DEMO_TARGETS[m]:g}", verdict))
    assert got == expected, line

    # each trained model's own equivariance line: EON keeps the contract exactly, VoteNet does not
    lines = {}
    for x in out.splitlines():
        match = re.fullmatch(r" +(\S+) +worst box deviation (\S+) \((exact|not equivariant)\); "
                             r"objects turned in place: matched IoU (\S+) at 0 deg, (\S+) at \S+ deg "
                             r"\(detected \d+% / \d+%; (\d+) objects\)", x)
        if match:
            assert match[1] not in lines, x
            lines[match[1]] = (float(match[2]), match[3], float(match[4]))
            assert 0.0 <= float(match[5]) <= float(match[4]) <= 1.0 and int(match[6]) > 0, x  # the worst angle's IoU
    assert set(lines) == set(METHODS), lines
    worst, verdict, _ = lines["EON-VoteNet"]
    assert verdict == "exact" and worst <= EQUIVARIANCE_TOLERANCE, lines
    worst, verdict, _ = lines["VoteNet"]
    assert verdict == "not equivariant" and worst > EQUIVARIANCE_TOLERANCE, lines

    assert (tmp_path / "demo.rrd").stat().st_size > 10_000
    assert (tmp_path / "summary.txt").read_text().splitlines()[0] == "procedural val split, AP@0.25 (percent)"
    # running it again resumes the finished runs instead of training them anew
    checkpoint = tmp_path / "demo_votenet" / "checkpoints" / "last.pt"
    written = checkpoint.stat().st_mtime_ns
    run_demo(tmp_path, quick=True)
    assert checkpoint.stat().st_mtime_ns == written
