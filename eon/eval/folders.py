"""`eon eval --predictions DIR --labels DIR`: score a folder of prediction files against a folder of label files, both in
the user-data layout (`eon.data.readers.custom`: ``<scene>.txt``, one box per line)."""

from __future__ import annotations

import os
from pathlib import Path

from eon.data.readers.custom import boxes_to_scene, default_classes_file, read_classes, read_labels
from eon.eval.indoor import IndoorEvaluator


def evaluate_label_folders(predictions_dir, labels_dir, classes_file=None, up_axis: str = "z",
                           iou_thresholds=(0.25, 0.5)) -> tuple[dict, list[str], list[str]]:
    """Score a folder of predictions (``<scene>.txt`` with a SCORE column) against a folder of
    labels, with the indoor evaluator (`eon.eval.indoor`, VoteNet protocol).

    The scenes are those of the predictions folder; each needs a label file. Returns
    (`IndoorEvaluator.compute` results, scenes evaluated, labelled scenes without predictions).
    """
    predictions_dir, labels_dir = Path(predictions_dir), Path(labels_dir)
    for folder in (predictions_dir, labels_dir):
        if not folder.is_dir():
            raise ValueError(f"{folder}: folder does not exist")
    if os.path.samefile(predictions_dir, labels_dir):  # hard/symbolic links count
        raise ValueError(f"{predictions_dir}: the predictions folder is the labels folder ({labels_dir}); "
                         "scoring labels against themselves says nothing")
    classes, _ = read_classes(classes_file if classes_file is not None else default_classes_file(labels_dir))
    predicted = {p.stem: p for p in sorted(predictions_dir.glob("*.txt")) if not p.name.startswith(".")}
    if not predicted:
        raise ValueError(f"{predictions_dir}: no prediction files (<scene>.txt)")
    evaluator = IndoorEvaluator(classes, iou_thresholds)
    for scene, path in predicted.items():
        gt_path = labels_dir / f"{scene}.txt"
        if not gt_path.is_file():
            raise ValueError(f"{path}: no label file {gt_path} for this scene")
        pred, gt = read_labels(path, classes, need_scores=True), read_labels(gt_path, classes)
        evaluator.update(
            [{"boxes": boxes_to_scene(pred.boxes, up_axis), "scores": pred.scores, "labels": pred.labels}],
            [{"boxes": boxes_to_scene(gt.boxes, up_axis), "labels": gt.labels}],
        )
    unpredicted = sorted(p.stem for p in labels_dir.glob("*.txt") if p.stem not in predicted and not p.name.startswith("."))
    return evaluator.compute(), list(predicted), unpredicted
