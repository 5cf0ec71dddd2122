"""Where a street detector loses each class: a stage-by-stage count on validation streets.

    python bench/street_diagnosis.py street_pointrcnn --checkpoint runs/x/checkpoints/last.pt [--scenes 40] [overrides...]

For every ground-truth object of each class (KITTI classes, every difficulty) on the first
``--scenes`` validation streets of the config (its own sampling of points: ``data.num_points``,
``data.ground_share``), in the order the detector works:

- points: its points among the sampled ones (median; "no points": the share with none);
- fg prob: the highest foreground probability among its points (median): segmentation;
- in candidates: the share with a point among the ``model.num_candidates`` best scored;
- stage 1 >= t: the share for which one of its own points proposes a box of 3D IoU above the
  class's KITTI threshold t (0.7 Car, 0.5 Pedestrian / Cyclist): the point head;
- RoI >= t: the share with a selected RoI (any seed's) above t: selection (NMS, num_rois);
- detected >= t: the share with a final detection of its class above t (any score).

Then the KITTI 3D AP40 (moderate) of the refined detections and of the RoIs themselves (scored by
their foreground probability), so a refinement that loses what stage one found shows. Prints a
table; nothing is written.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from eon.eval.kitti import MIN_OVERLAP  # noqa: E402
from eon.experiment import build_dataset, class_names, load_experiment  # noqa: E402
from eon.geometry.iou import box_iou_3d  # noqa: E402
from eon.pipeline import evaluate, load_detector, make_collate  # noqa: E402
from eon.train.trainer import SeededScenes  # noqa: E402

COLUMNS = ("objects", "points", "no points", "fg prob", "in candidates", "stage 1 >= t", "RoI >= t", "detected >= t")


def _best_iou(boxes: torch.Tensor, gt: torch.Tensor) -> float:
    """Highest 3D IoU of any of boxes [N,7] with gt [7] (0 without boxes)."""
    return float(box_iou_3d(boxes, gt[None]).max()) if len(boxes) else 0.0


def diagnose(detector, scenes, config, batch_size: int = 4) -> dict[str, dict[str, float]]:
    """{class: {column: value}} over ``scenes`` (see the module doc)."""
    names = class_names(config.data)
    rows = {name: {key: [] for key in ("points", "fg", "candidate", "stage1", "roi", "detected")} for name in names}
    detector.eval()
    collate = make_collate(config.data.max_objects)
    for start in range(0, len(scenes), batch_size):
        batch = collate([scenes[i] for i in range(start, min(start + batch_size, len(scenes)))])
        with torch.no_grad():
            out = detector(batch)
        for s in range(out.batch_size[0]):
            instance = out["instance"][s]
            seed_index = out["seed", "index"][s]
            seed_instance = instance[seed_index]
            scores = out["point", "scores"][s]
            boxes = out["point", "boxes"][s]
            rank = torch.empty_like(seed_index)
            rank[torch.argsort(scores, descending=True, stable=True)] = torch.arange(len(rank))
            rois = out["roi", "boxes"][s][out["roi", "mask"][s]]
            det_mask = out["detection", "mask"][s]
            det_boxes, det_labels = out["detection", "boxes"][s][det_mask], out["detection", "labels"][s][det_mask]
            for k in torch.nonzero(out["gt", "mask"][s]).flatten().tolist():
                name = names[int(out["gt", "labels"][s][k])]
                gt, threshold, r = out["gt", "boxes"][s][k], MIN_OVERLAP.get(name, 0.5), rows[name]
                own = torch.nonzero(seed_instance == k).flatten()
                r["points"].append(int((instance == k).sum()))
                r["fg"].append(float(scores[own].max()) if len(own) else 0.0)
                r["candidate"].append(bool(len(own)) and int(rank[own].min()) < config.model.num_candidates)
                r["stage1"].append(_best_iou(boxes[own], gt) > threshold)
                r["roi"].append(_best_iou(rois, gt) > threshold)
                r["detected"].append(_best_iou(det_boxes[det_labels == names.index(name)], gt) > threshold)
    table = {}
    for name, r in rows.items():
        n = len(r["points"])
        share = lambda key: 100.0 * sum(r[key]) / n if n else float("nan")  # noqa: E731
        table[name] = {
            "objects": n, "points": statistics.median(r["points"]) if n else float("nan"),
            "no points": 100.0 * sum(p == 0 for p in r["points"]) / n if n else float("nan"),
            "fg prob": statistics.median(r["fg"]) if n else float("nan"),
            "in candidates": share("candidate"), "stage 1 >= t": share("stage1"), "RoI >= t": share("roi"),
            "detected >= t": share("detected"),
        }
    return table


def stage_one_ap(detector, scenes, config) -> dict:
    """KITTI results of the RoIs taken as the detections (scored by foreground probability)."""
    refinement = detector["refinement"]
    forward = refinement.forward

    def rois_as_detections(td):
        td = forward(td)
        td.set(("proposal", "boxes"), td["roi", "boxes"])
        td.set(("proposal", "objectness"), td["roi", "scores"] * td["roi", "mask"])
        return td

    refinement.forward = rois_as_detections
    try:
        return evaluate(detector, scenes, config)
    finally:
        refinement.forward = forward


def format_table(table: dict, refined: dict, first: dict) -> str:
    """`diagnose`'s table with the 3D AP40 (moderate) of `evaluate` (refined) and `stage_one_ap` (RoIs), markdown."""
    lines = ["| class | " + " | ".join(COLUMNS) + " | 3D AP40 mod refined | 3D AP40 mod RoIs |",
             "|---" * (len(COLUMNS) + 3) + "|"]
    for name, row in table.items():
        cells = [f"{row['objects']}", f"{row['points']:.0f}", f"{row['no points']:.0f}", f"{row['fg prob']:.2f}",
                 *(f"{row[c]:.0f}" for c in COLUMNS[4:])]
        cells += [f"{r[name]['3d']['AP40']['moderate']:.1f}" for r in (refined, first)]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config")
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--scenes", type=int, default=40)
    parser.add_argument("overrides", nargs="*")
    args = parser.parse_intermixed_args(argv)
    config = load_experiment(args.config, [f"data.street.num_val_scenes={args.scenes}", *args.overrides])
    if config.model.detector not in ("pointrcnn", "eon_pointrcnn"):
        parser.error(f"{args.config} is not a PointRCNN config (detector {config.model.detector!r})")
    detector = load_detector(config, args.checkpoint)
    scenes = SeededScenes(build_dataset(config.data, "val", train=False), config.train.seed, 0)
    table = diagnose(detector, scenes, config)
    refined, first = evaluate(detector, scenes, config), stage_one_ap(detector, scenes, config)
    print(f"{args.config} {' '.join(args.overrides)}: {args.checkpoint}, {args.scenes} validation streets; "
          f"shares in percent, t = {MIN_OVERLAP}")
    print(format_table(table, refined, first))
    return 0


if __name__ == "__main__":
    sys.exit(main())
