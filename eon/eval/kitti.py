"""The KITTI object benchmark protocol on CPU: AP (2D, BEV, 3D) and AOS at 11 and 40 recall positions.

Follows the official devkit (``evaluate_object.cpp``; same rules as its widely used Python port):

- Difficulties easy/moderate/hard (`eon.data.readers.kitti.difficulty_levels`, the one rule the dataset
  shares): ground truth with 2D height <= 40/25/25 px, occlusion > 0/1/2 or truncation >
  0.15/0.3/0.5 is ignored (neither TP nor FN). Detections with 2D height < the minimum are
  ignored (a match to them is neither TP nor FP).
- Ground truth of the neighbouring class (Van for Car, Person_sitting for Pedestrian) is ignored;
  other classes are not considered at all (a detection on them is a false positive).
- Overlaps: 2D IoU of the image boxes; BEV and 3D IoU of the CAMERA-frame boxes (label_2's
  location, h w l, rotation_y; BEV in the camera x-z plane, height along camera y), as the devkit
  reads them from the label files. The lidar frame is tilted from the camera's by the calibration
  (~0.015 rad in KITTI), so overlaps computed on lidar boxes differ (up to ~0.01 IoU).
- Matching, per frame, ground truth in order: among the unassigned detections of the class with
  overlap STRICTLY above the class threshold (0.7 Car, 0.5 Pedestrian/Cyclist), a ground truth
  takes the one of highest overlap (the first ignored one if no valid one overlaps).
- Score thresholds come from the scores of the true positives (first matching pass, highest score
  wins) via `get_thresholds` with 41 sample points; precision (and AOS) at each threshold is made
  monotone from the right; AP|R11 averages the 11 positions 0, 4, ..., 40, AP|R40 the 40
  positions 1..40. As in the devkit, fewer than 41 true positives leave the remaining positions
  at 0, so small evaluation sets cannot reach 100.
- DontCare, 2D metric only: an unmatched detection whose image box lies inside a DontCare box by
  more than the class threshold (intersection over the detection's area > 0.7 Car, > 0.5
  Pedestrian/Cyclist) is not a false positive. In BEV and 3D the devkit compares the detection
  with DontCare's placeholder box (located at -1000 m), an overlap that is always 0: no effect.
- AOS uses the 2D matching (as the devkit): sum over TP of (1 + cos(alpha_gt - alpha_det)) / 2,
  divided by TP + FP. When any detection has alpha = -10 (KITTI's "unknown"), AOS is not
  evaluated at all (the devkit's rule) and its entries are None.

Frames are dicts of label_2 fields. Ground truth: ``name`` [K] str (KITTI types, DontCare
included), ``bbox`` [K,4] image box (x1, y1, x2, y2) px, ``truncated`` [K], ``occluded`` [K],
``alpha`` [K], ``location`` [K,3] bottom-face centre in the rectified camera frame (m),
``dimensions`` [K,3] (h, w, l) m, ``rotation_y`` [K] (DontCare rows may hold anything in the last
three). Detections: ``name`` [D], ``bbox`` [D,4], ``score`` [D], ``alpha`` [D], ``location``,
``dimensions``, ``rotation_y``. Other keys are ignored. Results are in percent; an entry is
None where the class has no valid ground truth at that difficulty (``num_gt`` [difficulty] = 0)
or, for AOS only, where AOS was not evaluated (alpha = -10).
"""

from __future__ import annotations

import os
from typing import Mapping, Sequence

import numpy as np
import torch

from eon.data.readers.kitti import DIFFICULTY_NAMES as DIFFICULTIES
from eon.data.readers.kitti import MIN_HEIGHT, difficulty_levels
from eon.geometry.boxes import validate_boxes

KITTI_CLASSES = ("Car", "Pedestrian", "Cyclist")
MIN_OVERLAP = {"Car": 0.7, "Pedestrian": 0.5, "Cyclist": 0.5}
# the devkit's second overlap set for BEV and 3D (OpenPCDet prints it beside the first): "bev_loose", "3d_loose"
LOOSE_OVERLAP = {"Car": 0.5, "Pedestrian": 0.25, "Cyclist": 0.25}
NEIGHBOUR_CLASS = {"Car": "Van", "Pedestrian": "Person_sitting"}
METRICS = ("bbox", "bev", "3d")
NUM_SAMPLE_POINTS = 41
UNKNOWN_ALPHA = -10.0


def get_thresholds(scores: np.ndarray, num_gt: int, num_sample_points: int = NUM_SAMPLE_POINTS) -> np.ndarray:
    """The devkit's score thresholds: walking the TP scores in descending order, keep a score when
    its recall is at least as close to the next recall target (0, 1/(n-1), 2/(n-1), ...) as the
    next score's recall; every kept score advances the target. Returns at most ``len(scores)``."""
    scores = np.sort(np.asarray(scores, dtype=np.float64))[::-1]
    kept, target = [], 0.0
    for i, score in enumerate(scores):
        last = i == len(scores) - 1
        recall, next_recall = (i + 1) / num_gt, (i + 2) / num_gt
        if not last and next_recall - target < target - recall:
            continue
        kept.append(score)
        target += 1.0 / (num_sample_points - 1)
    return np.asarray(kept, dtype=np.float64)


def image_box_overlap(a: np.ndarray, b: np.ndarray, over_first_area: bool = False) -> np.ndarray:
    """[N,4],[M,4] image boxes (x1, y1, x2, y2) -> [N,M] IoU, or intersection / area of a's box."""
    a, b = np.asarray(a, np.float64).reshape(-1, 4), np.asarray(b, np.float64).reshape(-1, 4)
    w = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0])
    h = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1])
    inter = np.clip(w, 0, None) * np.clip(h, 0, None)
    area_a = ((a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1]))[:, None]
    area_b = ((b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]))[None, :]
    denom = area_a if over_first_area else area_a + area_b - inter
    return np.divide(inter, denom, out=np.zeros_like(inter), where=denom > 0)


def _array(frame: Mapping, key: str, shape_tail: tuple, where: str, dtype=np.float64) -> np.ndarray:
    if key not in frame:
        raise ValueError(f"{where}: missing key {key!r}")
    value = frame[key]
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu().numpy()
    try:
        arr = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{where}: {key!r} is not numeric ({err})") from None
    return arr.reshape(-1, *shape_tail) if shape_tail else arr.reshape(-1)


def _read_frame(frame: Mapping, is_gt: bool, where: str) -> dict:
    if "name" not in frame:
        raise ValueError(f"{where}: missing key 'name'")
    names = [str(n) for n in frame["name"]]
    out = {"name": names, "bbox": _array(frame, "bbox", (4,), where), "alpha": _array(frame, "alpha", (), where),
           "location": _array(frame, "location", (3,), where), "dimensions": _array(frame, "dimensions", (3,), where),
           "rotation_y": _array(frame, "rotation_y", (), where)}
    fields = ("truncated", "occluded") if is_gt else ("score",)
    for key in fields:
        out[key] = _array(frame, key, (), where)
    for key, arr in out.items():
        if key != "name" and len(arr) != len(names):
            raise ValueError(f"{where}: {len(names)} names but {len(arr)} rows in {key!r}")
    care = np.array([n != "DontCare" for n in names], dtype=bool)
    if not is_gt and not care.all():  # a DontCare detection is of no evaluated class: the devkit skips it
        out = {key: ([n for n, c in zip(names, care) if c] if key == "name" else arr[care]) for key, arr in out.items()}
        names, care = out["name"], care[care]
    for key in ("bbox", "alpha", *fields):
        if not np.isfinite(out[key]).all():
            raise ValueError(f"{where}: {key!r} contains NaN or inf")
    out["boxes"] = camera_boxes_in_scene_format(out["location"], out["dimensions"], out["rotation_y"])
    validate_boxes(torch.from_numpy(out["boxes"][care]), f"{where} camera boxes (location, dimensions, rotation_y)")
    out["care"] = care
    return out


def camera_boxes_in_scene_format(location, dimensions_hwl, rotation_y) -> np.ndarray:
    """label_2 camera boxes (bottom centre [K,3], h w l [K,3], rotation_y [K]) -> [K,7] boxes in our
    format in the right-handed frame (camera x, camera z, -camera y): there a box's BEV is its
    camera x-z footprint and its height runs along camera y, the devkit's overlaps, computed by
    our rotated-box IoU. The length axis (cos ry, 0, -sin ry) has yaw -ry in that frame."""
    location = np.asarray(location, np.float64).reshape(-1, 3)
    h, w, l = np.asarray(dimensions_hwl, np.float64).reshape(-1, 3).T
    centre = np.stack([location[:, 0], location[:, 2], h / 2 - location[:, 1]], axis=1)
    return np.concatenate([centre, np.stack([l, w, h, -np.asarray(rotation_y, np.float64).reshape(-1)], axis=1)], axis=1)


class KittiEvaluator:
    """Accumulates frames; `compute` -> {class: {"bbox"|"bev"|"3d"|"aos": {"AP11"|"AP40": {difficulty: %}}}}."""

    def __init__(self, classes: Sequence[str] = KITTI_CLASSES):
        unknown = [c for c in classes if c not in MIN_OVERLAP]
        if unknown:
            raise ValueError(f"unknown KITTI classes {unknown}; expected some of {list(MIN_OVERLAP)}")
        self.classes = tuple(classes)
        self.reset()

    def reset(self) -> None:
        self._frames: list[tuple[dict, dict]] = []

    @property
    def num_frames(self) -> int:
        return len(self._frames)

    def update(self, gt_frames: Sequence[Mapping], det_frames: Sequence[Mapping]) -> None:
        """Add frames: one ground-truth dict and one detection dict per frame (see the module doc)."""
        if len(gt_frames) != len(det_frames):
            raise ValueError(f"{len(gt_frames)} ground-truth frames but {len(det_frames)} detection frames")
        for gt, det in zip(gt_frames, det_frames):
            where = f"frame {len(self._frames)}"
            self._frames.append((_read_frame(gt, True, f"{where} ground truth"), _read_frame(det, False, f"{where} detections")))

    def compute(self) -> dict:
        """{class: {"bbox"|"bev"|"3d"|"aos"|"bev_loose"|"3d_loose": {"AP11"|"AP40": {"easy"|"moderate"|"hard":
        percent | None}}, "num_gt": {difficulty: number of valid ground-truth objects}}}; the _loose
        entries match at `LOOSE_OVERLAP`."""
        overlaps = [_frame_overlaps(gt, det) for gt, det in self._frames]
        with_aos = not any((det["alpha"] == UNKNOWN_ALPHA).any() for _, det in self._frames)
        results = {}
        for cls in self.classes:
            results[cls] = {m: {"AP11": {}, "AP40": {}} for m in (*METRICS, "aos", "bev_loose", "3d_loose")}
            results[cls]["num_gt"] = {}
            dc_hits = [_dontcare_hits(gt, det, MIN_OVERLAP[cls]) for gt, det in self._frames]
            no_hits = [np.zeros_like(hits) for hits in dc_hits]
            for d, difficulty in enumerate(DIFFICULTIES):
                cleaned = [(_clean_gt(gt, cls, d), _clean_det(det, cls, d)) for gt, det in self._frames]
                results[cls]["num_gt"][difficulty] = sum(int((ig_gt == 0).sum()) for ig_gt, _ in cleaned)
                runs = [(m, m, MIN_OVERLAP[cls]) for m in METRICS]
                runs += [(f"{m}_loose", m, LOOSE_OVERLAP[cls]) for m in ("bev", "3d")]
                for key, m, min_overlap in runs:
                    metric_overlaps = [o[m] for o in overlaps]
                    precision, aos = _precision_curve(self._frames, cleaned, metric_overlaps,
                                                      dc_hits if m == "bbox" else no_hits, min_overlap,
                                                      m == "bbox" and with_aos)
                    for name, curve in [(key, precision)] + ([("aos", aos)] if m == "bbox" else []):
                        results[cls][name]["AP11"][difficulty] = _average(curve, range(0, NUM_SAMPLE_POINTS, 4))
                        results[cls][name]["AP40"][difficulty] = _average(curve, range(1, NUM_SAMPLE_POINTS))
        return results


def _average(curve: np.ndarray | None, positions: range) -> float | None:
    """Mean of a [41] curve over recall positions, in percent."""
    return None if curve is None else float(curve[list(positions)].sum() / len(positions) * 100)


def kitti_eval(gt_frames: Sequence[Mapping], det_frames: Sequence[Mapping], classes: Sequence[str] = KITTI_CLASSES) -> dict:
    """One-shot `KittiEvaluator` on lists of frames."""
    evaluator = KittiEvaluator(classes)
    evaluator.update(gt_frames, det_frames)
    return evaluator.compute()


def _frame_overlaps(gt: dict, det: dict) -> dict:
    """Per metric [D,K] overlaps of detections with ground truth (0 for DontCare columns)."""
    from eon.geometry.iou import box_iou_3d, box_iou_bev

    out = {"bbox": image_box_overlap(det["bbox"], gt["bbox"])}
    care = gt["care"]
    for name, fn in (("bev", box_iou_bev), ("3d", box_iou_3d)):
        full = np.zeros((len(det["name"]), len(gt["name"])))
        if full.size and care.any():
            full[:, care] = fn(torch.from_numpy(det["boxes"]), torch.from_numpy(gt["boxes"][care])).numpy()
        out[name] = full
    return out


def _dontcare_hits(gt: dict, det: dict, min_overlap: float) -> np.ndarray:
    """bool [D]: the detection's image box lies inside some DontCare box by more than ``min_overlap``
    (intersection over the detection's area)."""
    dc = gt["bbox"][~gt["care"]]
    if len(dc) == 0 or len(det["name"]) == 0:
        return np.zeros(len(det["name"]), dtype=bool)
    return (image_box_overlap(det["bbox"], dc, over_first_area=True) > min_overlap).any(axis=1)


def _clean_gt(gt: dict, cls: str, d: int) -> np.ndarray:
    """int [K]: 0 valid, 1 ignored (neighbour class or outside the difficulty), -1 not considered."""
    name = np.array([n.lower() for n in gt["name"]])
    same = name == cls.lower()
    neighbour = name == NEIGHBOUR_CLASS.get(cls, "").lower()
    level = difficulty_levels(gt["bbox"][:, 3] - gt["bbox"][:, 1], gt["occluded"], gt["truncated"])
    outside = (level < 0) | (level > d)
    return np.where(same & ~outside, 0, np.where(neighbour | same, 1, -1))


def _clean_det(det: dict, cls: str, d: int) -> np.ndarray:
    """int [D]: 0 valid, 1 ignored (2D height under the minimum), -1 another class."""
    name = np.array([n.lower() for n in det["name"]])
    height = np.abs(det["bbox"][:, 3] - det["bbox"][:, 1])
    return np.where(height < MIN_HEIGHT[d], 1, np.where(name == cls.lower(), 0, -1))


def _precision_curve(frames, cleaned, overlaps, dc_hits, min_overlap: float, with_aos: bool):
    """[41] monotone precision (and AOS) at the devkit's thresholds, or (None, None) without valid gt."""
    num_valid = sum(int((ig_gt == 0).sum()) for ig_gt, _ in cleaned)
    if num_valid == 0:
        return None, None
    tp_scores = []
    for (gt, det), (ig_gt, ig_det), ov in zip(frames, cleaned, overlaps):
        tp_scores.extend(_tp_scores(ov, ig_gt, ig_det, det["score"], min_overlap))
    thresholds = get_thresholds(np.array(tp_scores), num_valid)
    stats = np.zeros((len(thresholds), 4))  # tp, fp, fn, similarity
    for (gt, det), (ig_gt, ig_det), ov, dc in zip(frames, cleaned, overlaps, dc_hits):
        stats += _statistics(ov, ig_gt, ig_det, det["score"], gt["alpha"], det["alpha"], dc, thresholds, min_overlap)
    tp, fp, sim = stats[:, 0], stats[:, 1], stats[:, 3]
    precision, aos = np.zeros(NUM_SAMPLE_POINTS), np.zeros(NUM_SAMPLE_POINTS)
    np.divide(tp, tp + fp, out=precision[: len(tp)], where=tp + fp > 0)
    np.divide(sim, tp + fp, out=aos[: len(tp)], where=tp + fp > 0)
    monotone = lambda x: np.maximum.accumulate(x[::-1])[::-1]  # noqa: E731
    return monotone(precision), (monotone(aos) if with_aos else None)


def _tp_scores(ov, ig_gt, ig_det, scores, min_overlap) -> list[float]:
    """First pass (no score threshold): each considered gt takes the highest-scoring overlapping detection."""
    assigned = np.zeros(len(scores), dtype=bool)
    out = []
    for i in np.nonzero(ig_gt != -1)[0]:
        cand = ~assigned & (ig_det != -1) & (ov[:, i] > min_overlap)
        if not cand.any():
            continue
        j = int(np.argmax(np.where(cand, scores, -np.inf)))  # first of the highest scores
        assigned[j] = True
        if ig_gt[i] == 0 and ig_det[j] == 0:
            out.append(float(scores[j]))
    return out


def _statistics(ov, ig_gt, ig_det, scores, gt_alpha, det_alpha, dc_hit, thresholds, min_overlap) -> np.ndarray:
    """Second pass at every threshold at once: [T,4] (tp, fp, fn, orientation similarity) of one frame."""
    num_t = len(thresholds)
    if len(scores) == 0:  # every valid gt is missed
        return np.tile([0.0, 0.0, float((ig_gt == 0).sum()), 0.0], (num_t, 1))
    active = (scores[None, :] >= thresholds[:, None]) & (ig_det != -1)[None, :]  # [T,D]
    assigned = np.zeros_like(active)
    tp, fn, sim = np.zeros(num_t), np.zeros(num_t), np.zeros(num_t)
    rows = np.arange(num_t)
    for i in np.nonzero(ig_gt != -1)[0]:
        cand = active & ~assigned & (ov[:, i] > min_overlap)[None, :]
        valid, ignored = cand & (ig_det == 0)[None, :], cand & (ig_det == 1)[None, :]
        has_valid, has_ignored = valid.any(axis=1), ignored.any(axis=1)
        # the valid detection of highest overlap (first on ties), else the first ignored one
        j = np.where(has_valid, np.argmax(np.where(valid, ov[None, :, i], -np.inf), axis=1), np.argmax(ignored, axis=1))
        found = has_valid | has_ignored
        assigned[rows[found], j[found]] = True
        if ig_gt[i] == 0:
            fn += ~found
            tp += has_valid
            sim += np.where(has_valid, (1.0 + np.cos(gt_alpha[i] - det_alpha[j])) / 2.0, 0.0)
    fp = (active & ~assigned & (ig_det == 0)[None, :] & ~dc_hit[None, :]).sum(axis=1)
    return np.stack([tp, fp, fn, sim], axis=1)


def format_kitti_table(
    results_by_method: Mapping[str, Mapping], metric: str = "3d", ap: str = "AP11", classes: Sequence[str] = KITTI_CLASSES
) -> str:
    """The paper's Table 3 layout: rows = methods, columns = class x (Easy, Moderate, Hard), in percent,
    then a row of the valid ground-truth objects per column (of the first method's evaluation).
    A cell without a number says why: "no gt" (no valid ground truth of the class at that
    difficulty) or "n/a" (AOS not evaluated: some detection has alpha = -10); a footnote explains."""
    overlap = LOOSE_OVERLAP if metric.endswith("_loose") else MIN_OVERLAP
    top = ["Method"] + [f"{c} (IoU={overlap[c]:g})" for c in classes]
    sub = [""] + ["Easy", "Moderate", "Hard"] * len(classes)
    rows, notes = [], []
    for method, r in results_by_method.items():
        cells = [method]
        for c in classes:
            for d in DIFFICULTIES:
                v = r[c][metric][ap][d]
                cells.append(f"{v:.2f}" if v is not None else "no gt" if r[c]["num_gt"][d] == 0 else "n/a")
        rows.append(cells)
    if results_by_method:
        first = next(iter(results_by_method.values()))
        rows.append(["gt objects", *(str(first[c]["num_gt"][d]) for c in classes for d in DIFFICULTIES)])
    if any("no gt" in r for r in rows):
        notes.append("no gt: the class has no valid ground truth at that difficulty (AP undefined).")
    if any("n/a" in r for r in rows):
        notes.append("n/a: AOS not evaluated, some detection has alpha = -10 (unknown), as in the devkit.")
    widths = [max(len(r[i]) for r in [sub, *rows]) for i in range(len(sub))]
    group = [sum(widths[1 + 3 * k : 4 + 3 * k]) + 4 for k in range(len(classes))]
    group = [max(g, len(t)) for g, t in zip(group, top[1:])]
    lines = [f"{metric} {ap}".ljust(widths[0]) + "  " + "  ".join(t.center(g) for t, g in zip(top[1:], group))]
    fmt = lambda cells: "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths)))  # noqa: E731
    lines += [fmt(sub), "-" * len(fmt(sub))] + [fmt(r) for r in rows] + notes
    return "\n".join(lines)


def gt_frame_from_annotations(annotations) -> dict:
    """The ground-truth dict of one frame from `eon.data.readers.kitti.KittiDataset.frame_annotations`."""
    objects = annotations.objects
    return {
        "name": list(objects.types),
        "bbox": objects.bbox2d,
        "truncated": objects.truncated,
        "occluded": objects.occluded,
        "alpha": objects.alpha,
        "location": objects.location,
        "dimensions": objects.dims_hwl,
        "rotation_y": objects.rotation_y,
        "boxes": annotations.lidar_boxes,
    }


def write_label_2(path: str | os.PathLike, detections: Mapping) -> None:
    """Write one frame's detections as a KITTI label_2 results file (server/devkit format).

    detections: a detection frame (module doc: ``name``, ``bbox``, ``score``, ``alpha`` and the
    camera box ``location``, ``dimensions`` h w l, ``rotation_y``), e.g.
    `eon.pipeline.kitti_detection_frame`'s; truncation/occlusion are written as -1.
    """
    det = _read_frame(detections, False, f"detections for {path}")
    lines = []
    for k, name in enumerate(det["name"]):
        x1, y1, x2, y2 = det["bbox"][k]
        (h, w, l), (x, y, z) = det["dimensions"][k], det["location"][k]
        lines.append(
            f"{name} -1 -1 {det['alpha'][k]:.4f} {x1:.2f} {y1:.2f} {x2:.2f} {y2:.2f} "
            f"{h:.4f} {w:.4f} {l:.4f} {x:.4f} {y:.4f} {z:.4f} {det['rotation_y'][k]:.4f} {det['score'][k]:.6f}"
        )
    with open(path, "w") as f:
        f.write("".join(line + "\n" for line in lines))
