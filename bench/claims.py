"""The summary of every paper claim at the top of docs/results.md (and in the README): one row
per claim, the paper's figure, ours, and a verdict (holds / does not hold / within seed noise /
not measured, with why), filled from the finished runs of the study and of the benches that
measure the rest (`bench/single_view.py`, `bench/turned_objects.py`, `bench/study_outdoor.py`,
`bench/performance.py`'s speed block). Nothing here trains.
"""

from __future__ import annotations

import json
import re
import statistics
from pathlib import Path

from bench.study_runs import finished

# (key, the claim, the paper's figure): the rows of the table, in this order
CLAIMS = (
    ("table1", "EON-VoteNet beats VoteNet (Table 1)", "+6.3 mAP@0.25 (56.7 vs 50.4)"),
    ("unusual", "EON-VoteNet beats VoteNet on unusual object orientations", "(the paper's motivation)"),
    ("liu", "EON-Liu et al. beats Liu et al. (Table 1)", "+4.8 (57.2 vs 52.4)"),
    ("ion", "Suspension beats invariant pooling: EON > ION (supplement)", "+5.2 (56.7 vs 51.5)"),
    ("suspension", "Suspend at the seeds: EON > PreEON and > FullEON (Table 4)", "56.7 vs 54.5 / 52.7"),
    ("bins", "N = 4 orientation bins is best (supplement)", "peak at N = 4"),
    ("objaug", "Object-rotation augmentation hurts both detectors (supplement)", "VoteNet -0.7, EON -3.1"),
    ("nocs", "EON-VoteNet beats VoteNet + NOCS pose (supplement)", "56.7 vs 50.7"),
    ("oracles", "Oracle orientation / segmentation / both raise EON-VoteNet (Table 5)", "64.0 / 65.3 / 69.8 vs 56.7"),
    ("single", "Single views: EON's gain smaller but consistent (Table 2, SUN RGB-D)", "+3.1 (vs +6.3 on ScanNetV2)"),
    ("figure1", "An object turned in place keeps EON's detection (Figure 1)", "(qualitative)"),
    ("outdoor", "EON-PointRCNN helps pedestrians most, cars little (KITTI)", "Ped. mod. +5.2, Car mod. +0.3"),
    ("cost", "EON-VoteNet costs little more than VoteNet (supplement)", "92.8 vs 85.3 ms, 1.10M vs 0.96M params"),
)
WHY_NOT = {  # why a claim has no verdict yet, when its runs are missing
    "outdoor": "not measured: both outdoor detectors must first learn pedestrians and cyclists (issue 31)",
    "cost": "not measured: run `make bench` (writes the speed block this reads)",
    "figure1": "not measured here: its curves are not in the study folder yet: `python bench/turned_objects.py --runs <study folder>` "
               "saves them (docs/results.md's section on it was written before it did)",
}
SPREAD_FALLBACK = 1.5  # points: the main comparison's seed std when it has fewer than 2 seeds


def _map(result, split="val", key="mAP@0.25") -> float:
    return 100 * result[split][key]


def paired_gaps(runs: dict, eon: str, plain: str, split: str = "val", key: str = "mAP@0.25") -> list[float]:
    """Seed by seed, ``eon``'s minus ``plain``'s ``key`` on ``split`` (points); ``runs``: {method:
    [result per seed]}, the two runs of a seed side by side."""
    return [_map(e, split, key) - _map(p, split, key) for e, p in zip(runs[eon], runs[plain])]


def seed_verdict(per_seed: list[float]) -> str:
    """A gap measured in several seeds: it holds when every seed agrees."""
    if min(per_seed) > 0:
        return "holds"
    if max(per_seed) < 0:
        return "does not hold"
    return f"mixed ({sum(g > 0 for g in per_seed)} of {len(per_seed)} seeds)"


def _gap_verdict(gap: float, spread: float) -> str:
    if abs(gap) < 2 * spread:
        return f"within seed noise (gap under 2x the seed std, {2 * spread:.1f})"
    return "holds" if gap > 0 else "does not hold"


class Claims:
    """Verdicts by claim key, then `table`."""

    def __init__(self):
        self.rows: dict[str, tuple[str, str]] = {}
        self.spread = SPREAD_FALLBACK

    def record(self, key: str, ours: str, verdict: str) -> None:
        self.rows[key] = (ours, verdict)

    def table(self) -> str:
        lines = ["| Claim | paper | ours (procedural) | verdict |", "|---|---|---|---|"]
        for key, claim, paper in CLAIMS:
            ours, verdict = self.rows.get(key, ("-", WHY_NOT.get(key, "not measured: its section has not run yet")))
            lines.append(f"| {claim} | {paper} | {ours} | {verdict} |")
        return "\n".join(lines)

    # -- the sections' claims ---------------------------------------------------------------

    def main(self, runs: dict, eon="EON-VoteNet", plain="VoteNet", keys=("table1", "unusual")) -> None:
        """``runs``: {method: [result per seed]} of a paired comparison."""
        if len(runs[eon]) > 1 and keys[0] == "table1":
            self.spread = statistics.stdev(_map(r) for r in runs[eon])
        for key, split in zip(keys, ("val", "unusual")):
            per_seed = paired_gaps(runs, eon, plain, split)
            mean = statistics.mean(per_seed)
            ours = (f"{statistics.mean(_map(r, split) for r in runs[eon]):.1f} vs "
                    f"{statistics.mean(_map(r, split) for r in runs[plain]):.1f} ({mean:+.1f}, {len(per_seed)} seed"
                    f"{'s' if len(per_seed) > 1 else ''}{', ' + split if split != 'val' else ''})")
            verdict = seed_verdict(per_seed) if len(per_seed) > 1 else _gap_verdict(mean, self.spread)
            self.record(key, ours, verdict)

    def pairs(self, found: dict) -> None:
        """The one-seed ablation rows (`bench.study.section_pairs`' results by label)."""
        eon = found.get("EON-VoteNet", found.get("EON-VoteNet N=4"))
        if eon is None:
            return

        def gap(label):
            return _map(eon) - _map(found[label])

        if "ION-VoteNet" in found:
            self.record("ion", f"{_map(eon):.1f} vs {_map(found['ION-VoteNet']):.1f}", _gap_verdict(gap("ION-VoteNet"), self.spread))
        if {"PreEON-VoteNet", "FullEON-VoteNet"} <= found.keys():
            gaps = [gap("PreEON-VoteNet"), gap("FullEON-VoteNet")]
            verdicts = [_gap_verdict(g, self.spread) for g in gaps]
            self.record("suspension", f"{_map(eon):.1f} vs {_map(found['PreEON-VoteNet']):.1f} / "
                        f"{_map(found['FullEON-VoteNet']):.1f}",
                        verdicts[0] if verdicts[0] == verdicts[1] else f"PreEON: {verdicts[0]}; FullEON: {verdicts[1]}")
        bins = {int(label.split("=")[1]): found[label] for label in found if label.startswith("EON-VoteNet N=")}
        if len(bins) >= 3:
            best = max(bins, key=lambda n: _map(bins[n]))
            ours = ", ".join(f"N={n} {_map(r):.1f}" for n, r in sorted(bins.items()))
            second = max(_map(r) for n, r in bins.items() if n != best)
            close = _map(bins[best]) - second < 2 * self.spread
            self.record("bins", ours, ("holds" if best == 4 else "does not hold") +
                        (f" (best N = {best}; the runner-up within seed noise)" if close else f" (best N = {best})"))
        if {"VoteNet + ObjAug", "VoteNet", "EON-VoteNet + ObjAug"} <= found.keys():
            deltas = [_map(found["VoteNet + ObjAug"]) - _map(found["VoteNet"]), _map(found["EON-VoteNet + ObjAug"]) - _map(eon)]
            verdicts = {_gap_verdict(-d, self.spread) for d in deltas}
            self.record("objaug", f"VoteNet {deltas[0]:+.1f}, EON {deltas[1]:+.1f}",
                        verdicts.pop() if len(verdicts) == 1 else "mixed")
        if "VoteNet+NOCS" in found:
            self.record("nocs", f"{_map(eon):.1f} vs {_map(found['VoteNet+NOCS']):.1f}", _gap_verdict(gap("VoteNet+NOCS"), self.spread))
        oracles = ["Oracle (ori.)", "Oracle (seg.)", "Oracle (ori. and seg.)"]
        if set(oracles) <= found.keys():
            gains = [-gap(label) for label in oracles]
            verdicts = {_gap_verdict(g, self.spread) for g in gains}
            self.record("oracles", " / ".join(f"{_map(found[label]):.1f}" for label in oracles) + f" vs {_map(eon):.1f}",
                        verdicts.pop() if len(verdicts) == 1 else "mixed: " + ", ".join(f"{g:+.1f}" for g in gains))

    def single_view(self, out: Path, seed: int) -> None:
        from bench.single_view import ROWS, smaller_but_consistent

        results = {(m, v): finished(c, seed, _epochs(c), out) for m, v, c in ROWS}
        if any(r is None for r in results.values()):
            return
        full = _map(results["EON-VoteNet", "full"]) - _map(results["VoteNet", "full"])
        single = _map(results["EON-VoteNet", "single"]) - _map(results["VoteNet", "single"])
        verdict = smaller_but_consistent(full, single)
        if abs(single) < 2 * self.spread:
            verdict += " (the single-view gap within seed noise)"
        self.record("single", f"{single:+.1f} (vs {full:+.1f} full scans, seed {seed})", verdict)

    def turned_objects(self, out: Path) -> None:
        path = out / "turned_objects.json"
        if not path.is_file():
            return
        curves = json.loads(path.read_text())
        ours, drops = [], {}
        for method, c in curves.items():
            worst = min(range(len(c["iou"])), key=c["iou"].__getitem__)
            drops[method] = c["iou"][0] - c["iou"][worst]
            ours.append(f"{method} matched IoU {c['iou'][0]:.2f} -> {c['iou'][worst]:.2f} ({c['angles_deg'][worst]:g} deg)")
        eon = drops.get("EON-VoteNet")
        verdict = "not measured" if eon is None else "holds" if eon < 0.05 else "does not hold"
        self.record("figure1", "; ".join(ours), verdict)

    def cost(self, speed_block: str) -> None:
        """From `bench/performance.py`'s inference table (scan2cad configs, batch 1)."""
        rows = {}
        for name, config in (("VoteNet", "scan2cad_votenet"), ("EON-VoteNet", "scan2cad_eon_votenet")):
            match = re.search(rf"^\| {re.escape(name)} \({config}\) \| ([\d.]+)M \| \d+ \| 1 \| (\d+) ", speed_block, re.M)
            if match:
                rows[name] = float(match[1]), float(match[2])
        if len(rows) < 2:
            return
        (p0, t0), (p1, t1) = rows["VoteNet"], rows["EON-VoteNet"]
        self.record("cost", f"{t1:.0f} vs {t0:.0f} ms ({t1 / t0:.2f}x, CPU, 40k points), {p1:.2f}M vs {p0:.2f}M "
                    f"({p1 / p0:.2f}x)", "holds for parameters" + (", and time" if t1 / t0 < 1.2 else
                                                                  f"; time {t1 / t0:.2f}x on CPU against the paper's 1.09x on a GPU"))


def _epochs(config: str) -> int:
    from eon.experiment import load_experiment

    return load_experiment(config).train.epochs
