"""`eon demo`: train EON-VoteNet and VoteNet on procedural rooms, evaluate both, compare.

Both models use the same data, seeds, schedule and budget (configs/demo_eon_votenet.yaml and
configs/demo_votenet.yaml differ only in the detector). The demo trains one after the other (each
a process with every core), evaluates both on the validation rooms and on the "unusual" split (objects at orientations unusual for the layout),
prints the paper-style tables side by side, checks the equivariance contract of both trained
models, and writes ``demo.rrd``: a rerun recording of one validation room with the ground truth
and both models' detections (open it with ``rerun runs/demo/demo.rrd``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import torch

from eon.eval.indoor import format_methods_table
from eon.experiment import class_names, load_experiment
from eon.pipeline import eval_datasets, evaluate_splits, load_detector, write_json
from eon.train.checkpoint import load_checkpoint

DEMO_CONFIGS = {"VoteNet": "demo_votenet", "EON-VoteNet": "demo_eon_votenet"}
# what the demo should show (issue "detectors that learn"): val mAP@0.25, percent
DEMO_TARGETS = {"VoteNet": 25.0, "EON-VoteNet": 45.0}


def run_demo(out_dir: str | Path = "runs/demo", quick: bool = False, seed: int = 0) -> dict:
    """``seed``: the training seed of both models (initial weights, data order, augmentation);
    the rooms stay the same."""
    out_dir = Path(out_dir)
    overrides = ["train.epochs=1", "data.procedural.num_train_scenes=8", "data.procedural.num_val_scenes=2"] if quick else []
    overrides.append(f"train.seed={seed}")
    # the second model reads the rooms the first generated (~25 s of generation)
    overrides.append(f"data.procedural.cache_dir={out_dir / 'rooms'}")
    results, detectors, configs = {}, {}, {}
    started = time.perf_counter()
    train_one_after_another(out_dir, overrides)
    print(f"== both trained in {time.perf_counter() - started:.0f} s; evaluating", flush=True)
    for method, name in DEMO_CONFIGS.items():
        config = load_experiment(name, overrides)
        detector = load_detector(config, out_dir / name / "checkpoints" / "last.pt")
        results[method] = final_evaluation(out_dir / name) or evaluate_splits(detector, config)
        detectors[method], configs[method] = detector, config

    names = class_names(configs["EON-VoteNet"].data)
    report = []
    for split in configs["EON-VoteNet"].data.eval_splits:
        for threshold in configs["EON-VoteNet"].eval.iou_thresholds:
            by_method = {m: r[split] for m, r in results.items()}
            report.append(f"procedural {split} split, AP@{threshold:g} (percent)")
            report.append(format_methods_table(by_method, names, threshold))
            report.append("")
    headline = _headline(results, configs["EON-VoteNet"].data.eval_splits)
    report.append(headline)
    report.append(_targets_line(results))
    steps = {m: load_checkpoint(out_dir / n / "checkpoints" / "last.pt")["step"] for m, n in DEMO_CONFIGS.items()}
    report.append(
        f"budget: {steps['EON-VoteNet']} optimizer steps each (batch {configs['EON-VoteNet'].train.batch_size}, "
        f"{configs['EON-VoteNet'].data.num_points} points per room), under 10 minutes of training on 2 CPU cores; both "
        "detectors are still early on their learning curves (VoteNet's climbs more slowly) - docs/results.md has "
        "longer budgets.")
    report.append(_equivariance_lines(detectors, configs))
    text = "\n".join(report)
    print(text)
    recording = write_recording(out_dir / "demo.rrd", detectors, configs["EON-VoteNet"])
    print(f"wrote {recording} (open it with: rerun {recording})")
    write_json(out_dir / "results.json", results)
    (out_dir / "summary.txt").write_text(text + "\n")
    print(f"demo finished in {time.perf_counter() - started:.0f} s; results in {out_dir}")
    return results


def final_evaluation(run_dir: Path) -> dict | None:
    """The evaluation `eon train` ran after the last step of ``run_dir`` ({split: summary}), or
    None when it is missing or older than the last checkpoint (then the demo evaluates anew)."""
    path = run_dir / "eval.jsonl"
    if not path.exists():
        return None
    lines = [line for line in path.read_text().splitlines() if line.strip()]
    last = json.loads(lines[-1]) if lines else {}
    step = load_checkpoint(run_dir / "checkpoints" / "last.pt")["step"]
    return last.get("results") if last.get("step") == step else None


def train_one_after_another(out_dir: Path, overrides: list[str]) -> None:
    """Train the demo models in turn, each in its own process with torch's default threads (every
    core). Measured on 2 cores (demo configs, 2026-12-16): side by side with one thread each a
    step takes 2.1 s (EON-VoteNet) and 1.0-1.2 s (VoteNet), the two processes slowing each other
    down; alone, EON-VoteNet takes 1.33 s with one thread and 0.88 s with two. So in turn, every
    core each. Progress lines are printed with the method's name in front."""
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    for method, name in DEMO_CONFIGS.items():
        command = [sys.executable, "-m", "eon.cli", "train", name, "--out", str(out_dir / name), "--resume", *overrides]
        print(f"== training {method}: {' '.join(command[1:])}", flush=True)
        process = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                   bufsize=1)
        try:
            _relay(method, process)
            code = process.wait()
        except KeyboardInterrupt:
            process.terminate()  # the trainer writes its last checkpoint; `eon demo` again resumes
            raise
        if code != 0:
            raise RuntimeError(f"training failed for {method} (see the lines above)")


def _relay(method: str, process: subprocess.Popen) -> None:
    for line in process.stdout:
        print(f"[{method}] {line.rstrip()}", flush=True)


def _headline(results: dict, splits) -> str:
    lines = ["mAP summary (percent):"]
    for split in splits:
        cells = []
        for method, by_split in results.items():
            r = by_split[split]
            cells.append(f"{method} {_pct(r.get('mAP@0.25'))} @0.25 / {_pct(r.get('mAP@0.5'))} @0.5")
        lines.append(f"  {split:<8} " + " | ".join(cells))
    return "\n".join(lines)


def _targets_line(results: dict) -> str:
    """Whether each model reached the demo's target val mAP@0.25, said plainly."""
    cells = []
    for method, target in DEMO_TARGETS.items():
        value = results[method].get("val", {}).get("mAP@0.25")
        reached = value is not None and 100 * value >= target
        cells.append(f"{method} {_pct(value).strip()} vs target {target:g} ({'met' if reached else 'NOT met'})")
    return "val mAP@0.25 targets: " + "; ".join(cells)


def _pct(value) -> str:
    return "n/a" if value is None else f"{100 * value:5.1f}"


def _equivariance_lines(detectors: dict, configs: dict) -> str:
    from eon.verify import probe_batch, verify

    rooms = min(TURN_SCENES, *(config.data.procedural.num_val_scenes for config in configs.values()))
    lines = [f"equivariance of the trained models (scenes rotated by C_4; every object of {rooms} validation "
             "rooms turned in place by 0-90 deg):"]
    for method, detector in detectors.items():
        report = verify(detector, probe_batch(configs[method], rooms), 4)
        lines.append(f"  {method:<12} worst box deviation {report.worst:.2e} "
                     f"({'exact' if report.passed else 'not equivariant'}); {report.turned.summary()}")
    return "\n".join(lines)


TURN_SCENES = 8  # validation rooms whose objects the demo turns in place (`eon.verify.turned_objects`)
DEMO_ROOMS = 9  # validation rooms the demo's recording chooses its thresholds and its room from


@torch.no_grad()
def write_recording(path: Path, detectors: dict, config, score_threshold: float | None = None) -> Path:
    """One validation room in a .rrd file with its blueprint: a 3D view per model, side by side and
    from the same camera, each with the ground truth (white wireframes) and the detections that
    model would keep (class colours, "class score" labels): those scoring at least
    ``score_threshold``, by default the model's best-F1 threshold over the first DEMO_ROOMS
    validation rooms (`operating_threshold`). The room is the first of those in which every model
    keeps a detection (room 0 if there is none)."""
    import rerun as rr

    from dashboards.blueprints import DEMO, demo_blueprint, demo_pred_entity
    from dashboards.scene import boxes3d, log_scene, overview_eye, truth_boxes3d
    from eon.data.collate import collate_scenes

    dataset = eval_datasets(config)["val"]
    names = list(class_names(config.data))
    batch = collate_scenes([dataset[i] for i in range(min(len(dataset), DEMO_ROOMS))], config.data.max_objects)
    outputs = {method: detector(batch.clone()) for method, detector in detectors.items()}
    thresholds = {m: operating_threshold(out, names) if score_threshold is None else score_threshold
                  for m, out in outputs.items()}  # fmt: skip
    kept = {m: out["detection", "mask"] & (out["detection", "scores"] >= thresholds[m]) for m, out in outputs.items()}
    room = next((b for b in range(batch.batch_size[0]) if all(k[b].any() for k in kept.values())), 0)
    points = batch["points"][room].numpy()
    titles = {m: f"{m}: {int(k[room].sum())} detections scoring >= {thresholds[m]:.2f}" for m, k in kept.items()}
    path.parent.mkdir(parents=True, exist_ok=True)
    recording = rr.RecordingStream("eon_demo")
    recording.save(str(path), default_blueprint=demo_blueprint(list(detectors), overview_eye(points), titles))
    recording.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    log_scene(recording, DEMO, points, names)
    gt_mask = batch["gt", "mask"][room]
    gt_boxes, gt_labels = batch["gt", "boxes"][room][gt_mask].numpy(), batch["gt", "labels"][room][gt_mask].numpy()
    recording.log(f"{DEMO}/gt", truth_boxes3d(gt_boxes, gt_labels, names), static=True)
    for method, out in outputs.items():
        boxes, labels, scores = (out["detection", key][room][kept[method][room]].numpy() for key in ("boxes", "labels", "scores"))
        recording.log(demo_pred_entity(method), boxes3d(boxes, labels, names, scores), static=True)
    how = (f"at least {score_threshold:g}" if score_threshold is not None else
           f"at least the score in its title, its best-F1 threshold (IoU 0.25) over the first {DEMO_ROOMS} validation rooms")
    legend = (f"**White wireframes**: the ground truth ({len(gt_boxes)} objects). **Coloured boxes**: the detections "
              f"of the model named above the view, coloured by class and labelled *class score*, scoring {how}. "
              f"Validation room {room}: the first in which every model keeps a detection. The same camera in every view.")
    recording.log(f"{DEMO}/legend", rr.TextDocument(legend, media_type="text/markdown"), static=True)
    recording.flush()
    recording.disconnect()
    return path


def operating_threshold(output, names) -> float:
    """The score threshold of best F1 (IoU 0.25, classes pooled) of a detector's ``output`` batch
    (with its ground truth)."""
    from eon.eval.indoor import IndoorEvaluator

    evaluator = IndoorEvaluator(names)
    evaluator.update_batch(output)
    return evaluator.operating_point(0.25)["threshold"]
