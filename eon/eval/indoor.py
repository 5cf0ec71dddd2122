"""Indoor detection metrics: per-class AP and recall at 3D IoU thresholds (VoteNet protocol).

This is the protocol of VoteNet's ``eval_det`` that the EON authors report (mAP@0.25, mAP@0.5):

- Per class, the detections of all scenes are sorted by descending score (stable sort, so ties keep
  the order in which they were added).
- Each detection is compared with every ground-truth box of its class in its scene and takes the
  one of highest 3D IoU (the first one on ties). It is a true positive when that IoU is STRICTLY
  greater than the threshold and that ground truth is not matched yet; otherwise it is a false
  positive. So a duplicate of a matched box is a false positive even when another, unmatched
  ground truth also overlaps it above the threshold (VOC rule: no fallback to the second best).
- Recall = TP / number of ground-truth boxes of the class; precision = TP / (TP + FP); AP is the
  area under the monotone precision envelope (`average_precision_voc`).
- A class without any ground truth has no AP: it is reported as ``None`` and left out of the mAP
  and the AR (a class with ground truth but no detection has AP 0 and recall 0).

Boxes are ``(cx, cy, cz, dx, dy, dz, yaw)`` in the scene frame (DESIGN.md). Results are plain
JSON-serialisable dicts: floats in [0, 1], ``None`` where a value is undefined.
"""

from __future__ import annotations

import math
from typing import Callable, Mapping, Sequence

import numpy as np
import torch
from torch import Tensor

from eon.geometry.boxes import validate_boxes

IouFn = Callable[[Tensor, Tensor], Tensor]


def average_precision_voc(recall: np.ndarray, precision: np.ndarray) -> float:
    """VOC AP (``use_07_metric=False``): area under the monotone precision envelope.

    recall, precision [D]: the cumulative values after each detection in descending-score order.
    Sentinels (recall 0 and 1, precision 0) are appended, precision is made non-increasing from
    the right, and ``sum (r[i+1] - r[i]) * p[i+1]`` is taken where recall changes.
    """
    recall = np.asarray(recall, dtype=np.float64)
    precision = np.asarray(precision, dtype=np.float64)
    if recall.shape != precision.shape or recall.ndim != 1:
        raise ValueError(f"recall {recall.shape} and precision {precision.shape} must be 1-D of equal length")
    r = np.concatenate([[0.0], recall, [1.0]])
    p = np.concatenate([[0.0], precision, [0.0]])
    p = np.maximum.accumulate(p[::-1])[::-1]
    changes = np.nonzero(r[1:] != r[:-1])[0]
    return float(np.sum((r[changes + 1] - r[changes]) * p[changes + 1]))


def match_detections(
    det_scene: np.ndarray,
    det_scores: np.ndarray,
    det_ious: Sequence[np.ndarray],
    num_gt: Sequence[int],
    iou_threshold: float,
) -> np.ndarray:
    """Greedy VOC matching of one class's detections; returns bool [D], True for true positives.

    det_scene [D] scene index of each detection; det_scores [D]; det_ious[d] [K_s] the IoUs of
    detection d with the ground truth of its class in its scene (``K_s = num_gt[scene]``).
    The result is in the input order (not the score order).
    """
    taken = [np.zeros(int(k), dtype=bool) for k in num_gt]
    is_tp = np.zeros(len(det_scores), dtype=bool)
    for d in np.argsort(-np.asarray(det_scores, dtype=np.float64), kind="stable"):
        ious = det_ious[d]
        if ious.size == 0:
            continue
        best = int(np.argmax(ious))  # first maximum, like VoteNet's strict ">" scan
        if ious[best] > iou_threshold and not taken[det_scene[d]][best]:
            taken[det_scene[d]][best] = True
            is_tp[d] = True
    return is_tp


def precision_recall(is_tp_sorted: np.ndarray, num_gt: int) -> tuple[np.ndarray, np.ndarray]:
    """Cumulative (recall [D], precision [D]) of detections already in descending-score order."""
    tp = np.cumsum(is_tp_sorted, dtype=np.float64)
    fp = np.cumsum(~is_tp_sorted, dtype=np.float64)
    return tp / num_gt, tp / np.maximum(tp + fp, np.finfo(np.float64).eps)


def _to_tensor(x, dtype: torch.dtype, name: str) -> Tensor:
    if isinstance(x, Tensor):
        return x.detach().to("cpu", dtype)
    try:
        return torch.as_tensor(np.asarray(x), dtype=dtype)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}: cannot read as a {dtype} tensor ({err})") from None


class IndoorEvaluator:
    """Accumulates per-scene detections and ground truth; `compute` gives AP/mAP/AR per threshold.

    ``iou_fn(a [N,7], b [M,7]) -> [N,M]`` defaults to `eon.geometry.iou.box_iou_3d` (evaluated in
    float64). Call `update` with per-scene lists or `update_batch` with a detector output batch.
    """

    def __init__(
        self,
        class_names: Sequence[str],
        iou_thresholds: Sequence[float] = (0.25, 0.5),
        iou_fn: IouFn | None = None,
    ):
        if len(class_names) == 0:
            raise ValueError("class_names must not be empty")
        self.class_names = tuple(class_names)
        self.iou_thresholds = tuple(float(t) for t in iou_thresholds)
        if iou_fn is None:
            from eon.geometry.iou import box_iou_3d as iou_fn
        self.iou_fn = iou_fn
        self.reset()

    def reset(self) -> None:
        self._scenes: list[tuple[dict, dict]] = []  # (detections, ground truth), tensors

    @property
    def num_scenes(self) -> int:
        return len(self._scenes)

    def update(self, predictions: Sequence[Mapping], ground_truths: Sequence[Mapping]) -> None:
        """Add scenes. predictions[i]: {"boxes" [D,7], "scores" [D], "labels" [D]};
        ground_truths[i]: {"boxes" [K,7], "labels" [K]} (tensors or arrays, scene frame)."""
        if len(predictions) != len(ground_truths):
            raise ValueError(f"{len(predictions)} predictions but {len(ground_truths)} ground truths: one each per scene")
        for pred, gt in zip(predictions, ground_truths):
            scene = f"scene {len(self._scenes)}"
            self._scenes.append((self._check(pred, True, scene), self._check(gt, False, scene)))

    def update_batch(self, td) -> None:
        """Add a TensorDict batch [B] with ("detection", boxes/scores/labels/mask) and ("gt", boxes/labels/mask)."""
        det_mask = td.get(("detection", "mask")).bool()
        gt_mask = td.get(("gt", "mask")).bool()
        predictions, ground_truths = [], []
        for b in range(det_mask.shape[0]):
            keep, keep_gt = det_mask[b], gt_mask[b]
            predictions.append(
                {
                    "boxes": td.get(("detection", "boxes"))[b][keep],
                    "scores": td.get(("detection", "scores"))[b][keep],
                    "labels": td.get(("detection", "labels"))[b][keep],
                }
            )
            ground_truths.append({"boxes": td.get(("gt", "boxes"))[b][keep_gt], "labels": td.get(("gt", "labels"))[b][keep_gt]})
        self.update(predictions, ground_truths)

    def _check(self, entry: Mapping, is_prediction: bool, scene: str) -> dict:
        kind = "prediction" if is_prediction else "ground truth"
        keys = ("boxes", "scores", "labels") if is_prediction else ("boxes", "labels")
        missing = [k for k in keys if k not in entry]
        if missing:
            raise ValueError(f"{scene}: {kind} is missing {missing}")
        out = {"boxes": _to_tensor(entry["boxes"], torch.float64, f"{scene} {kind} boxes").reshape(-1, 7)}
        out["labels"] = _to_tensor(entry["labels"], torch.long, f"{scene} {kind} labels").reshape(-1)
        validate_boxes(out["boxes"], f"{scene} {kind} boxes")
        n = out["boxes"].shape[0]
        if out["labels"].shape[0] != n:
            raise ValueError(f"{scene}: {kind} has {n} boxes but {out['labels'].shape[0]} labels")
        bad = (out["labels"] < 0) | (out["labels"] >= len(self.class_names))
        if bad.any():
            raise ValueError(
                f"{scene}: {kind} has unknown class label {int(out['labels'][bad][0])} "
                f"(expected 0..{len(self.class_names) - 1}: {', '.join(self.class_names)})"
            )
        if is_prediction:
            out["scores"] = _to_tensor(entry["scores"], torch.float64, f"{scene} prediction scores").reshape(-1)
            if out["scores"].shape[0] != n:
                raise ValueError(f"{scene}: prediction has {n} boxes but {out['scores'].shape[0]} scores")
            if not torch.isfinite(out["scores"]).all():
                raise ValueError(f"{scene}: prediction scores contain NaN or inf")
        return out

    def compute(self) -> dict:
        """{"AP@t": {class: ap | None}, "mAP@t": x | None, "Recall@t": {class: r | None}, "AR@t": x | None}
        for every threshold t (keys use ``f"{t:g}"``, e.g. "AP@0.25", "AP@0.5")."""
        per_class = [self._class_inputs(c) for c in range(len(self.class_names))]
        results: dict = {}
        for t in self.iou_thresholds:
            aps, recalls = {}, {}
            for name, (scene, scores, ious, num_gt) in zip(self.class_names, per_class):
                total_gt = int(sum(num_gt))
                if total_gt == 0:
                    aps[name] = recalls[name] = None
                    continue
                is_tp = match_detections(scene, scores, ious, num_gt, t)
                order = np.argsort(-scores, kind="stable")
                recall, precision = precision_recall(is_tp[order], total_gt)
                aps[name] = average_precision_voc(recall, precision)
                recalls[name] = float(recall[-1]) if recall.size else 0.0
            key = f"{t:g}"
            results[f"AP@{key}"] = aps
            results[f"mAP@{key}"] = _mean(aps.values())
            results[f"Recall@{key}"] = recalls
            results[f"AR@{key}"] = _mean(recalls.values())
        return results

    def operating_point(self, iou_threshold: float = 0.25) -> dict:
        """The score threshold a user would keep detections at: the one of best F1 with all classes
        pooled (a detection at or above it is kept; matching as in `compute`). Returns
        {"threshold", "precision", "recall", "f1"}; threshold 1.0 and zeros without detections."""
        matched, scores, total_gt = [], [], 0
        for c in range(len(self.class_names)):
            scene, class_scores, ious, num_gt = self._class_inputs(c)
            total_gt += int(sum(num_gt))
            matched.append(match_detections(scene, class_scores, ious, num_gt, iou_threshold))
            scores.append(class_scores)
        matched, scores = np.concatenate(matched), np.concatenate(scores)
        if scores.size == 0:
            return {"threshold": 1.0, "precision": 0.0, "recall": 0.0, "f1": 0.0}
        order = np.argsort(-scores, kind="stable")
        tp = np.cumsum(matched[order], dtype=np.float64)
        kept = np.arange(1, scores.size + 1, dtype=np.float64)
        f1 = 2 * tp / (kept + max(total_gt, 1))
        best = int(np.argmax(f1))
        return {"threshold": float(scores[order][best]), "precision": float(tp[best] / kept[best]),
                "recall": float(tp[best] / max(total_gt, 1)), "f1": float(f1[best])}

    def _class_inputs(self, c: int):
        """Detections of class c over all scenes: scene [D], scores [D], IoU rows, gt count per scene."""
        scenes, scores, ious, num_gt = [], [], [], []
        for s, (pred, gt) in enumerate(self._scenes):
            d_sel, g_sel = pred["labels"] == c, gt["labels"] == c
            gt_boxes = gt["boxes"][g_sel]
            num_gt.append(gt_boxes.shape[0])
            det_boxes = pred["boxes"][d_sel]
            if det_boxes.shape[0] == 0:
                continue
            if gt_boxes.shape[0] == 0:
                iou = np.zeros((det_boxes.shape[0], 0))
            else:
                iou = self.iou_fn(det_boxes, gt_boxes).double().numpy()
            scenes.extend([s] * det_boxes.shape[0])
            scores.append(pred["scores"][d_sel].numpy())
            ious.extend(list(iou))
        scores_arr = np.concatenate(scores) if scores else np.zeros(0)
        return np.asarray(scenes, dtype=np.int64), scores_arr, ious, num_gt


def _mean(values) -> float | None:
    defined = [v for v in values if v is not None]
    return float(np.mean(defined)) if defined else None


def _cell(value) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{100.0 * value:.1f}"


def _render(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    lines = ["  ".join(h.ljust(w) if i == 0 else h.rjust(w) for i, (h, w) in enumerate(zip(header, widths)))]
    lines.append("  ".join("-" * w for w in widths))
    for row in rows:
        lines.append("  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(row, widths))))
    return "\n".join(lines)


def _thresholds_in(results: Mapping) -> list[str]:
    return [k[len("mAP@"):] for k in results if k.startswith("mAP@")]


def format_table(results: Mapping, class_names: Sequence[str], method: str = "") -> str:
    """The paper's Table 1 layout for one method: one row per IoU threshold, classes as columns
    (in the order of ``class_names``), mAP last; AP in percent, "-" for a class without ground truth."""
    rows = []
    for t in _thresholds_in(results):
        label = f"{method} AP@{t}".strip()
        rows.append([label, *(_cell(results[f"AP@{t}"].get(c)) for c in class_names), _cell(results[f"mAP@{t}"])])
    return _render(["Method", *class_names, "mAP"], rows)


def format_methods_table(
    results_by_method: Mapping[str, Mapping], class_names: Sequence[str], iou_threshold: float = 0.25
) -> str:
    """Several methods side by side at one threshold: rows = methods, classes as columns, mAP last."""
    t = f"{iou_threshold:g}"
    rows = [
        [method, *(_cell(r[f"AP@{t}"].get(c)) for c in class_names), _cell(r[f"mAP@{t}"])]
        for method, r in results_by_method.items()
    ]
    return _render([f"Method (AP@{t})", *class_names, "mAP"], rows)
