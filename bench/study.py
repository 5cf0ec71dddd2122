"""The paper's claims on the procedural benchmark -> docs/results.md.

Trains every comparison of the paper's tables on procedural rooms under one fixed, stated budget
(the procedural_* configs: 4096 points, a small KPConv backbone, 240 training rooms, their own 66
epochs or ``--epochs``), with the same seeds for both sides, evaluates on the validation rooms and on the
"unusual" split, and writes tables in the paper's layout with the paper's ScanNetV2/Scan2CAD
numbers beside ours. Runs are resumable: a finished run (and its evaluation) is reused, so
re-running the script only trains what is missing; ``--sections`` picks what to run.

    python bench/study.py                       # everything, 3 seeds for the main comparison
    python bench/study.py --sections main --seeds 0 1 2 --epochs 24   # a shorter schedule
    python bench/study.py --report-only         # rebuild docs/results.md from finished runs

The main comparison also continues each seed's VoteNet from the budget to ``--extend-epochs``
(default 4/3 of it) at the schedule's last LR, in a folder of its own: whether VoteNet's curve
has flattened at the budget is read off that table, not guessed from the curve's slope.

Several study processes may share one ``--out`` (one core each: ``OMP_NUM_THREADS=1``); a run
being trained by one is waited for by the others (``<run>/.study.lock`` holds its pid; the run of a
killed process is taken over and resumed from its last checkpoint). On the 2-core
machine of this repository's measurements one process with both cores gets more done: two
one-thread trainings side by side took 2.1 s (EON-VoteNet) and 1.0-1.2 s (VoteNet) a step,
against 0.88 s and about 0.4 s each in turn with two threads (demo configs).
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import bench.study_runs as study_runs  # noqa: E402
from bench.performance import BLOCK_START  # noqa: E402
from bench.claims import Claims, paired_gaps, seed_verdict  # noqa: E402
from bench.turned_objects import write_section  # noqa: E402
from bench.study_runs import NotRun, extend, run  # noqa: E402
from eon.experiment import load_experiment  # noqa: E402
from eon.pipeline import load_detector  # noqa: E402

# The paper's numbers (ScanNetV2 val, Scan2CAD labels), from its tables.
PAPER_TABLE1 = {  # AP@0.25 per class, paper's column order
    "VoteNet": dict(trash_bin=27.4, display=22.8, others=11.6, bathtub=40.1, chair=84.1, cabinet=47.5,
                    bookshelf=45.3, table=72.3, sofa=67.4, bed=85.4, mAP=50.4),
    "EON-VoteNet": dict(trash_bin=45.3, display=35.8, others=16.4, bathtub=49.1, chair=86.3, cabinet=51.9,
                        bookshelf=51.0, table=75.0, sofa=68.7, bed=87.2, mAP=56.7),
    "ION-VoteNet": dict(trash_bin=34.0, display=23.8, others=20.0, bathtub=43.9, chair=71.7, cabinet=47.1,
                        bookshelf=51.4, table=70.3, sofa=69.9, bed=83.5, mAP=51.5),
    # the text says +9.0 mAP / +37.0 display AP for EON-Liu; the table's rows below give +4.8 / +11.1
    "Liu et al.": dict(trash_bin=51.1, display=16.5, others=24.2, bathtub=38.8, chair=88.0, cabinet=49.2,
                       bookshelf=33.1, table=69.7, sofa=63.7, bed=89.7, mAP=52.4),
    "EON-Liu et al.": dict(trash_bin=63.5, display=27.6, others=33.4, bathtub=38.3, chair=89.9, cabinet=50.6,
                           bookshelf=35.6, table=71.0, sofa=66.1, bed=96.0, mAP=57.2),
}
PAPER_COLUMNS = ["trash_bin", "display", "others", "bathtub", "chair", "cabinet", "bookshelf", "table", "sofa", "bed"]
PAPER_MAP = {  # (mAP@0.25, mAP@0.5)
    "VoteNet": (50.4, 28.3), "EON-VoteNet": (56.7, 36.5), "PreEON-VoteNet": (54.5, 34.1),
    "FullEON-VoteNet": (52.7, 26.9), "VoteNet+NOCS": (50.7, 28.5), "Oracle (ori.)": (64.0, 42.9),
    "Oracle (seg.)": (65.3, 40.6), "Oracle (ori. and seg.)": (69.8, 47.0),
}
PAPER_OBJAUG = {"VoteNet": (49.7, 50.4), "EON-VoteNet": (53.6, 56.7)}  # mAP@0.25 (with, without)

SHIPPED_EPOCHS = load_experiment("procedural_votenet").train.epochs
EXTEND_EPOCHS = round(SHIPPED_EPOCHS * 4 / 3)  # VoteNet's continuation past the budget (--extend-epochs)

CLAIMS_START, CLAIMS_END = "<!-- claims: bench/study.py -->", "<!-- /claims -->"
SECTIONS = ("main", "ion", "suspension", "bins", "objaug", "oracles", "nocs", "liu")


def pct(x) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def mean_std(values) -> str:
    values = [v for v in values if v is not None]
    if not values:
        return "-"
    if len(values) == 1:
        return f"{100 * values[0]:.1f}"
    return f"{100 * statistics.mean(values):.1f} ± {100 * statistics.stdev(values):.1f}"


def map_row(name: str, results: list[dict], split: str) -> list[str]:
    return [name, mean_std([r[split]["mAP@0.25"] for r in results]), mean_std([r[split]["mAP@0.5"] for r in results])]


def table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


MAIN_CONFIGS = (("VoteNet", "procedural_votenet"), ("EON-VoteNet", "procedural_eon_votenet"))


def curve_overrides(epochs: int) -> list[str]:
    """The main comparison evaluates during training (six points), for its learning curve."""
    return [f"eval.every_epochs={max(1, epochs // 6)}"]


def section_main(args, out) -> str:
    runs = {m: [] for m, _ in MAIN_CONFIGS}
    for seed in args.seeds:  # seed by seed: a study cut short leaves whole pairs to report
        for method, config in MAIN_CONFIGS:
            runs[method].append(run(config, seed, args.epochs, out, curve_overrides(args.epochs)))
    lines = ["## EON-VoteNet vs VoteNet (paper Table 1)", ""]
    lines.append(f"Ours: procedural rooms, mean ± std over seeds {list(args.seeds)}; paper: ScanNetV2 val with "
                 "Scan2CAD labels. AP@0.25 per class (percent).")
    lines.append("")
    lines += [per_class_table(runs), ""]
    rows = []
    for split in ("val", "unusual"):
        rows += [map_row(f"{m} (ours, {split})", r, split) for m, r in runs.items()]
    rows += [[f"{m} (paper)", f"{PAPER_MAP[m][0]:.1f}", f"{PAPER_MAP[m][1]:.1f}"] for m in ("VoteNet", "EON-VoteNet")]
    lines += [table(["Method", "mAP@0.25", "mAP@0.5"], rows), ""]
    lines += [section_contract(args, out), ""]
    lines += [learning_curve(args, out), ""]
    if args.extend_epochs:
        lines += [continuation(args, out), ""]
    lines += [main_verdict(runs, len(args.seeds)), ""]
    meta = runs["EON-VoteNet"][0]["_meta"], runs["VoteNet"][0]["_meta"]
    lines.append(f"Budget per run: {meta[0]['steps']} steps (batch 8); time in training steps (from the training log) EON-VoteNet "
                 f"{meta[0]['train_seconds']:.0f} s, VoteNet {meta[1]['train_seconds']:.0f} s (seed {args.seeds[0]}).")
    lines.append("")
    return "\n".join(lines), runs


def per_class_table(runs: dict) -> str:
    """AP@0.25 per class of ``runs`` ({method: [results per seed]}) on val and unusual, then the
    paper's Table 1 rows of the same methods."""
    rows = []
    for split in ("val", "unusual"):
        for method, results in runs.items():
            cells = [mean_std([r[split]["AP@0.25"].get(c) for r in results]) for c in PAPER_COLUMNS]
            rows.append([f"{method} (ours, {split})", *cells, mean_std([r[split]["mAP@0.25"] for r in results])])
    for method in runs:
        rows.append([f"{method} (paper)", *(f"{PAPER_TABLE1[method][c]:.1f}" for c in PAPER_COLUMNS),
                     f"{PAPER_TABLE1[method]['mAP']:.1f}"])
    return table(["Method", *PAPER_COLUMNS, "mAP"], rows)


LIU_CONFIGS = (("Liu et al.", "procedural_group_free"), ("EON-Liu et al.", "procedural_eon_group_free"))


def section_liu(args, out, claims=None) -> str:
    """Liu et al. (Group-Free-3D) vs EON-Liu et al., with VoteNet and EON-VoteNet trained on the
    same budget beside them (same rooms, epochs, batch and seeds; PointNet++ backbone, 128
    queries, 2 decoder layers)."""
    seeds = args.liu_seeds or args.seeds
    epochs = args.liu_epochs or args.epochs
    runs = {m: [run(c, s, epochs, out) for s in seeds] for m, c in (*MAIN_CONFIGS, *LIU_CONFIGS)}
    lines = ["## Liu et al. vs EON-Liu et al. (paper Table 1)", "",
             f"Group-Free-3D (`procedural_group_free`: plain PointNet++, the authors' absolute position embeddings) "
             f"and EON-Liu et al. (`procedural_eon_group_free`: C_4, positional terms in each query's frame), "
             f"with VoteNet and EON-VoteNet on the same budget: {epochs} epochs, the same rooms and batch, "
             f"seeds {list(seeds)}, mean ± std; paper: ScanNetV2 val with Scan2CAD labels. "
             "AP@0.25 per class (percent).", "",
             per_class_table(runs), ""]
    rows = [map_row(f"{m} (ours, {split})", r, split) for split in ("val", "unusual") for m, r in runs.items()]
    rows += [[f"{m} (paper)", f"{PAPER_TABLE1[m]['mAP']:.1f}", f"{PAPER_MAP[m][1]:.1f}" if m in PAPER_MAP else ""]
             for m in runs]
    lines += [table(["Method", "mAP@0.25", "mAP@0.5"], rows), ""]
    lines += [main_verdict(runs, len(seeds), "EON-Liu et al.", "Liu et al."), ""]
    if claims is not None:
        claims.main(runs, "EON-Liu et al.", "Liu et al.", keys=("liu",))
    seconds = ", ".join(f"{m} {runs[m][0]['_meta']['train_seconds']:.0f} s" for m in runs)
    lines.append(f"Budget per run: {runs['EON-Liu et al.'][0]['_meta']['steps']} steps (batch 8); time in training "
                 f"steps (from the training log, seed {seeds[0]}): {seconds}.")
    lines.append("")
    return "\n".join(lines)


def main_verdict(runs: dict, num_seeds: int, eon: str = "EON-VoteNet", plain: str = "VoteNet") -> str:
    """The paper's two main claims for the pair (``eon``, ``plain``), read off this section's
    numbers (mean over seeds)."""
    def mean(method, split, key="mAP@0.25"):
        return 100 * statistics.mean(r[split][key] for r in runs[method])

    seed_words = {"holds": "in every seed", "does not hold": "in no seed"}
    if num_seeds == 1:
        lines = ["Read off the tables above (one seed: differences of a few points are within seed noise):"]
    else:
        lines = [f"Read off the tables above (mean over {num_seeds} seeds; each gap also seed by seed, "
                 "the two runs of a seed share its data order and augmentations):"]
    for split, claim in (("val", f"{eon} beats {plain} (Table 1)"),
                         ("unusual", f"{eon} beats {plain} on unusual object orientations")):
        gaps = [mean(eon, split, k) - mean(plain, split, k) for k in ("mAP@0.25", "mAP@0.5")]
        holds = "holds" if min(gaps) > 0 else ("does not hold" if max(gaps) < 0 else "mixed")
        line = f"- {claim}: {holds} here, {eon} - {plain} = {gaps[0]:+.1f} mAP@0.25, {gaps[1]:+.1f} mAP@0.5."
        if num_seeds > 1:
            per_seed = paired_gaps(runs, eon, plain, split)
            verdict = seed_verdict(per_seed)
            agree = seed_words.get(verdict, f"in {sum(g > 0 for g in per_seed)} of {len(per_seed)} seeds")
            line += f" Seed by seed (mAP@0.25): {', '.join(f'{g:+.1f}' for g in per_seed)}: {eon} ahead {agree}."
        lines.append(line)
    drops = {m: mean(m, "val") - mean(m, "unusual") for m in (plain, eon)}
    lines.append(f"- Drop from val to unusual rooms (mAP@0.25): {plain} {drops[plain]:.1f}, {eon} {drops[eon]:.1f}.")
    return "\n".join(lines)


def learning_curve(args, out) -> str:
    """mAP@0.25 (val / unusual) at every evaluation during training, per method, mean over the
    seeds whose run has that step (from each run's eval.jsonl; `bench/learning_curve.py` draws it)."""
    from dashboards.curves import eval_history

    curves = {}
    for method, name in MAIN_CONFIGS:
        by_step = {}
        for seed in args.seeds:
            for record in eval_history(out / study_runs.run_name(name, seed, args.epochs)):
                by_step.setdefault(record["step"], []).append(record["results"])
        curves[method] = by_step
    steps = sorted(set().union(*(c.keys() for c in curves.values())))
    if not steps:
        return "Learning curve: no evaluations during training were recorded."
    rows = []
    for step in steps:
        cells = [str(step)]
        for split in ("val", "unusual"):
            for method, _ in MAIN_CONFIGS:
                results = curves[method].get(step, [])
                cells.append(mean_std([r[split]["mAP@0.25"] for r in results if split in r]) if results else "-")
        rows.append(cells)
    header = ["step", *(f"{m} {split}" for split in ("val", "unusual") for m, _ in MAIN_CONFIGS)]
    runs = out.resolve().relative_to(REPO) if out.resolve().is_relative_to(REPO) else out
    picture = ("![val and unusual mAP@0.25 vs training step, VoteNet and EON-VoteNet](learning_curve.png)\n\n"
               f"(drawn from the runs' eval files by `python bench/learning_curve.py --runs {runs}"
               f"{'' if args.epochs == SHIPPED_EPOCHS else f' --epochs {args.epochs}'}`)")
    return f"Learning curve (mAP@0.25, percent, during training):\n\n{table(header, rows)}\n\n{picture}"


def continuation(args, out) -> str:
    """VoteNet continued past the budget to ``--extend-epochs`` at the schedule's last LR, after
    the pairs (`study_runs.extend`): does its learning curve still climb at the budget? A table
    of mAP at the budget and at each evaluation after it, mean over the seeds continued."""
    from dashboards.curves import eval_history

    config = dict(MAIN_CONFIGS)["VoteNet"]
    by_step, seeds, missing = {}, [], []  # step -> the continued seeds' results at that step
    for seed in args.seeds:
        try:
            extend(config, seed, args.epochs, args.extend_epochs, out, curve_overrides(args.epochs))
        except NotRun:
            missing.append(seed)
            continue
        seeds.append(seed)
        budget = max(r["step"] for r in eval_history(out / study_runs.run_name(config, seed, args.epochs)))
        for record in eval_history(out / study_runs.continuation_name(config, seed, args.epochs, args.extend_epochs)):
            if record["step"] >= budget:
                by_step.setdefault(record["step"], []).append(record["results"])
    title = (f"VoteNet continued from {args.epochs} to {args.extend_epochs} epochs at the schedule's last LR "
             f"(`bench/study.py --extend-epochs`)")
    if not seeds:
        return f"{title}: not run yet (seeds {missing})."
    steps = sorted(by_step)
    rows = [[f"{step}{' (budget)' if step == steps[0] else ''}",
             *(mean_std([r[split][key] for r in by_step[step]]) for split in ("val", "unusual") for key in ("mAP@0.25", "mAP@0.5"))]
            for step in steps]
    header = ["step", "val mAP@0.25", "val mAP@0.5", "unusual mAP@0.25", "unusual mAP@0.5"]
    note = f"Seeds {seeds}" + (f"; not run yet for seeds {missing}." if missing else ".")

    def mean_at(step, split):
        return 100 * statistics.mean(r[split]["mAP@0.25"] for r in by_step[step])

    change = ", ".join(f"{split} {mean_at(steps[-1], split) - mean_at(steps[0], split):+.1f}" for split in ("val", "unusual"))
    return (f"{title}. {note}\n\n{table(header, rows)}\n\nmAP@0.25 from step {steps[0]} to {steps[-1]} "
            f"(mean over the seeds continued): {change}.")


def section_contract(args, out) -> str:
    """The trained models' equivariance (scene rotated by C_4) and object-level figure (every
    object of 2 validation rooms turned in place by 0-90 deg: `eon.verify.turned_objects`)."""
    from eon.verify import probe_batch, verify

    rows = []
    for method, name in (("VoteNet", "procedural_votenet"), ("EON-VoteNet", "procedural_eon_votenet")):
        config = load_experiment(name)
        checkpoint = out / study_runs.run_name(name, args.seeds[0], args.epochs) / "checkpoints" / "last.pt"
        report = verify(load_detector(config, checkpoint), probe_batch(config, 2), 4)
        turned = report.turned
        worst = min(range(len(turned.angles_deg)), key=lambda i: turned.iou[i][0])
        rows.append([method, f"{report.worst:.1e}", "yes" if report.passed else "no",
                     f"{turned.iou[0][0]:.2f} / {turned.iou[worst][0]:.2f} ({turned.angles_deg[worst]:g} deg)"])
    header = ["Method (trained, seed %d)" % args.seeds[0], "worst deviation under C_4", "exact",
              "matched IoU of objects turned in place: 0 deg / worst angle"]
    return table(header, rows)


def section_pairs(title: str, note: str, pairs, args, out, paper=None, found=None) -> str:
    """A table of mAP@0.25/0.5 (val and unusual) for (label, config) pairs, seed = first seed;
    each finished run's results also go into ``found`` (label -> results) for the summary."""
    seed = args.seeds[0]
    rows = []
    missing = []
    for label, config in pairs:
        try:
            r = run(config, seed, args.epochs, out)
        except NotRun:  # --report-only with a run still training: the row says so
            missing.append(label)
            rows.append([label, "not run yet", "", "", "", "", ""])
            continue
        if found is not None:
            found[label] = r
        paper_cells = [f"{paper[label][0]:.1f}", f"{paper[label][1]:.1f}"] if paper and label in paper else ["", ""]
        rows.append([label, pct(r["val"]["mAP@0.25"]), pct(r["val"]["mAP@0.5"]), pct(r["unusual"]["mAP@0.25"]),
                     pct(r["unusual"]["mAP@0.5"]), *paper_cells])
    header = ["Method", "val mAP@0.25", "val mAP@0.5", "unusual mAP@0.25", "unusual mAP@0.5",
              "paper mAP@0.25", "paper mAP@0.5"]
    if len(missing) == len(pairs):
        raise NotRun(", ".join(missing))
    return f"## {title}\n\n{note} Seed {seed}.\n\n{table(header, rows)}\n"


def section_bins(args, found: dict, spread: float) -> str:
    """The bins table (N in 1, 2, 4, 6, 8, and VoteNet), and N = 1 against VoteNet-KPConv (the same
    function up to the foreground head: equal within twice the seed std ``spread``, or not)."""
    title = "Number of orientation bins N (supplement figure)"
    text = section_pairs(title, "N = 1 is VoteNet's function plus a foreground head; the paper reports a peak at N = 4.",
                         [*((f"EON-VoteNet N={n}", f"procedural_eon_votenet_n{n}" if n != 4 else "procedural_eon_votenet")
                            for n in (1, 2, 4, 6, 8)), ("VoteNet", "procedural_votenet")], args, args.out, found=found)
    if "EON-VoteNet N=1" in found and "VoteNet" in found:
        one, plain = (100 * found[k]["val"]["mAP@0.25"] for k in ("EON-VoteNet N=1", "VoteNet"))
        gap = one - plain
        same = (f"equal within seed noise (|gap| under 2x the seed std, {2 * spread:.1f})" if abs(gap) < 2 * spread
                else f"not equal: the gap is over 2x the seed std ({2 * spread:.1f})")
        text += (f"\nN = 1 against VoteNet-KPConv (the same backbone, no group): {one:.1f} vs {plain:.1f} val "
                 f"mAP@0.25 ({gap:+.1f}): {same}.\n")
    return text


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--epochs", type=int, help="epochs of every run, with the LR/BN schedule scaled "
                        "to it (default: the procedural configs' own, %d)" % SHIPPED_EPOCHS)
    parser.add_argument("--liu-seeds", type=int, nargs="+", help="seeds of the Liu et al. section (default: "
                        "--seeds); its runs cost several times EON-VoteNet's")
    parser.add_argument("--liu-epochs", type=int, help="epochs of the Liu et al. section, whose VoteNet and "
                        "EON-VoteNet rows are trained on the same budget (default: --epochs)")
    parser.add_argument("--extend-epochs", type=int, default=EXTEND_EPOCHS,
                        help="continue each seed's VoteNet of the main comparison to this many epochs at the "
                        "schedule's last LR, to show whether its curve has flattened (default %(default)s; 0: off)")
    parser.add_argument("--sections", nargs="+", default=list(SECTIONS), choices=SECTIONS)
    parser.add_argument("--out", type=Path, default=REPO / "runs" / "study")
    parser.add_argument("--results", type=Path, default=REPO / "docs" / "results.md")
    parser.add_argument("--outdoor-epochs", type=int, default=0, help="also run the outdoor comparison (bench/study_outdoor.py) for this many epochs")
    parser.add_argument("--readme", type=Path, default=REPO / "README.md",
                        help="also put the summary table into this file, between its claims markers")
    parser.add_argument("--report-only", action="store_true", help="write the tables from finished runs only")
    args = parser.parse_args(argv)
    args.epochs = args.epochs or SHIPPED_EPOCHS
    study_runs.REPORT_ONLY = args.report_only
    parts = [HEADER.format(command=" ".join(["python bench/study.py", *(argv if argv is not None else sys.argv[1:])]),
                           epochs=args.epochs, seeds=args.seeds)]
    def add(title, make):
        try:
            parts.append(make())
        except NotRun as missing:
            parts.append(f"## {title}\n\nNot run yet (missing: {missing}); run `python bench/study.py --sections ...` to train it.\n")

    claims, found = Claims(), {}

    def main_section():
        text, runs = section_main(args, args.out)
        claims.main(runs)
        return text

    if "main" in args.sections:
        add("EON-VoteNet vs VoteNet (paper Table 1)", main_section)
    if "ion" in args.sections:
        add("Suspension vs invariant pooling: ION (supplement)", lambda: section_pairs("Suspension vs invariant pooling: ION (supplement)", "Same equivariant seeds; ION max-pools them instead of suspending.",
                                   [("ION-VoteNet", "procedural_ion_votenet"), ("EON-VoteNet", "procedural_eon_votenet")], args, args.out,
                                   {"ION-VoteNet": (51.5, float("nan")), "EON-VoteNet": PAPER_MAP["EON-VoteNet"]}, found=found))
    if "suspension" in args.sections:
        add("Where to suspend (paper Table 4)", lambda: section_pairs("Where to suspend (paper Table 4)", "PreEON suspends one backbone layer earlier; FullEON keeps equivariance through aggregation.",
                                   [("PreEON-VoteNet", "procedural_pre_eon_votenet"), ("FullEON-VoteNet", "procedural_full_eon_votenet"),
                                    ("EON-VoteNet", "procedural_eon_votenet")], args, args.out, PAPER_MAP, found=found))
    if "bins" in args.sections:
        add("Number of orientation bins N (supplement figure)", lambda: section_bins(args, found, claims.spread))
    if "objaug" in args.sections:
        add("Object-rotation augmentation (supplement)", lambda: section_pairs("Object-rotation augmentation (supplement)", "ObjAug turns each training object by up to 30 degrees about its own axis. Paper columns: with / without ObjAug (mAP@0.25).",
                                   [("VoteNet + ObjAug", "procedural_votenet_objaug"), ("VoteNet", "procedural_votenet"),
                                    ("EON-VoteNet + ObjAug", "procedural_eon_votenet_objaug"), ("EON-VoteNet", "procedural_eon_votenet")],
                                   args, args.out, {"VoteNet + ObjAug": (PAPER_OBJAUG["VoteNet"][0], float("nan")),
                                                    "EON-VoteNet + ObjAug": (PAPER_OBJAUG["EON-VoteNet"][0], float("nan")),
                                                    "VoteNet": PAPER_MAP["VoteNet"], "EON-VoteNet": PAPER_MAP["EON-VoteNet"]}, found=found))
    if "oracles" in args.sections:
        add("Oracles (paper Table 5)", lambda: section_pairs("Oracles (paper Table 5)", "Ground-truth orientation bins and/or foreground segmentation at training and test.",
                                   [("Oracle (ori.)", "procedural_eon_votenet_oracle_orientation"), ("Oracle (seg.)", "procedural_eon_votenet_oracle_segmentation"),
                                    ("Oracle (ori. and seg.)", "procedural_eon_votenet_oracle_both"), ("EON-VoteNet", "procedural_eon_votenet")],
                                   args, args.out, PAPER_MAP, found=found))
    if "nocs" in args.sections:
        add("Category-level pose: VoteNet+NOCS (supplement)", lambda: section_pairs("Category-level pose: VoteNet+NOCS (supplement)", "A NOCS head whose Procrustes pose replaces the heading.",
                                   [("VoteNet+NOCS", "procedural_votenet_nocs"), ("VoteNet", "procedural_votenet")], args, args.out, PAPER_MAP, found=found))
    if "liu" in args.sections:
        add("Liu et al. vs EON-Liu et al. (paper Table 1)", lambda: section_liu(args, args.out, claims))
    if args.outdoor_epochs:
        from bench.study_outdoor import outdoor_section

        add("Outdoor: PointRCNN vs EON-PointRCNN (procedural streets)",
            lambda: outdoor_section(args.out / "outdoor", args.outdoor_epochs, args.seeds[:1]))
    # the speed section (bench/performance.py --results) and the notes after it belong to the
    # benchmarks: keep them as they are, after the study's sections
    previous = args.results.read_text() if args.results.exists() else ""
    claims.pairs(found)
    claims.single_view(args.out, args.seeds[0])
    claims.turned_objects(args.out)
    claims.cost(previous[previous.index(BLOCK_START):] if BLOCK_START in previous else "")
    summary = claims.table()
    parts.insert(1, f"## Summary: every claim of the paper\n\n{summary}\n")
    if args.readme and args.readme.is_file() and CLAIMS_START in args.readme.read_text():
        write_section(args.readme, summary, CLAIMS_START, CLAIMS_END)
    text = "\n".join(parts).replace("nan", "")
    args.results.parent.mkdir(parents=True, exist_ok=True)
    if BLOCK_START in previous:
        text = text.rstrip("\n") + "\n\n" + previous[previous.index(BLOCK_START):]
    args.results.write_text(text)
    print(text)
    print(f"[study] wrote {args.results}")
    return 0


HEADER = """# Results: the paper's claims on the procedural benchmark

Produced by `{command}` (see `bench/study.py`). Every number below is measured by that command on
this repository's procedural rooms (`eon.data.synthetic.indoor`): 240 training rooms, 40 validation rooms
and 40 rooms of the "unusual" split (objects at orientations unusual for the layout, the paper's
"chairs facing the wall"), rooms axis-aligned up to a uniform 5-degree jitter as ScanNet scans are
(`data.procedural.room_orientation: aligned`), 4096 points per room, 256 proposals, the CPU-sized KPConv backbone of
`configs/procedural_eon_votenet.yaml`, {epochs} epochs at batch 8, seeds {seeds}. Both sides of
every comparison share data, seeds, schedule and budget; nothing was tuned for either side. The
paper's numbers are for ScanNetV2 with Scan2CAD labels at full scale (180 epochs, 40k points) and
are printed beside ours for the shape of each claim, not as a target: at most about an hour of two CPU
cores per model is a tiny fraction of the paper's training, so absolute values are far lower.

"""


if __name__ == "__main__":
    sys.exit(main())
