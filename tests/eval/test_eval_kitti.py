"""KITTI protocol: ignore rules, devkit thresholds, tables, label_2 writing, and a loop-by-loop reference."""

import math
import os
import random
from pathlib import Path

import numpy as np
import pytest
import torch

from eon.eval.kitti import (
    DIFFICULTIES,
    KittiEvaluator,
    format_kitti_table,
    get_thresholds,
    gt_frame_from_annotations,
    kitti_eval,
    write_label_2,
)
from eon.geometry.iou import box_iou_3d, box_iou_bev

SIZES = {"Car": (4.0, 1.8, 1.5), "Van": (5.0, 2.0, 2.0), "Truck": (8.0, 2.5, 3.0), "Pedestrian": (0.8, 0.6, 1.7),
         "Person_sitting": (0.8, 0.6, 1.2), "Cyclist": (1.8, 0.6, 1.7), "Misc": (1.0, 1.0, 1.0)}


def obj(name, slot, height_px=60.0, occluded=0, truncated=0.0, alpha=0.3):
    """One object in its own slot: lidar box at x = 10 * slot, image box at u = 60 * slot."""
    dx, dy, dz = SIZES.get(name, (1.0, 1.0, 1.0))
    return {"name": name, "bbox": [60.0 * slot, 100.0, 60.0 * slot + 50.0, 100.0 + height_px], "truncated": truncated,
            "occluded": occluded, "alpha": alpha, "boxes": [10.0 * slot, 0.0, 0.0, dx, dy, dz, 0.1 * slot]}


def gt_frame(objects):
    column = lambda key, width: np.array([o[key] for o in objects], dtype=np.float64).reshape(len(objects), width)  # noqa: E731
    return {"name": [o["name"] for o in objects], "bbox": column("bbox", 4), "boxes": column("boxes", 7),
            **{k: column(k, 1)[:, 0] for k in ("truncated", "occluded", "alpha")}}


def det_frame(objects, scores):
    return {"name": [o["name"] for o in objects], "bbox": np.array([o["bbox"] for o in objects]).reshape(-1, 4),
            "score": np.array(scores, dtype=np.float64), "boxes": np.array([o["boxes"] for o in objects]).reshape(-1, 7),
            "alpha": np.array([o["alpha"] for o in objects], dtype=np.float64)}


def many_objects(name, num_frames=5, per_frame=12):
    """Frames of objects at every difficulty: per frame, 10 easy, 1 moderate-only (occluded 1), 1 hard-only (height 30 px)."""
    frames = []
    for _ in range(num_frames):
        objs = [obj(name, s) for s in range(per_frame - 2)]
        objs += [obj(name, per_frame - 2, occluded=1), obj(name, per_frame - 1, height_px=30.0)]
        frames.append(objs)
    return frames


def perfect(frames, extra_gt=(), extra_det=()):
    gts, dets = [], []
    for f, objs in enumerate(frames):
        more_gt = [o for fi, o in extra_gt if fi == f]
        more_det = [(o, s) for fi, o, s in extra_det if fi == f]
        gts.append(gt_frame(objs + more_gt))
        dets.append(det_frame(objs + [o for o, _ in more_det], [0.5 + 0.001 * k for k in range(len(objs))] + [s for _, s in more_det]))
    return gts, dets


def test_get_thresholds_follows_the_devkit_walk():
    # 100 gt, 100 TP scores: one threshold per 1/40 of recall, at the scores of recall ~ k/40
    scores = np.linspace(1.0, 0.01, 100)
    t = get_thresholds(scores, 100)
    assert len(t) == 41 and t[0] == 1.0 and t[-1] == pytest.approx(0.01)
    assert t[20] == pytest.approx(scores[49])  # recall 0.5 -> the 50th score
    # few TPs: one threshold per score, no more
    assert get_thresholds(np.array([0.2, 0.9, 0.5]), 3).tolist() == [0.9, 0.5, 0.2]


def test_perfect_detections_give_100_everywhere():
    frames = many_objects("Car") + many_objects("Pedestrian") + many_objects("Cyclist")
    r = kitti_eval(*perfect(frames))
    for cls in ("Car", "Pedestrian", "Cyclist"):
        for metric in ("bbox", "bev", "3d", "aos"):
            for ap in ("AP11", "AP40"):
                assert r[cls][metric][ap] == {d: pytest.approx(100.0) for d in DIFFICULTIES}, (cls, metric, ap)


def test_small_sets_keep_the_devkit_quirk():
    # 3 gt, 3 perfect detections -> 3 thresholds only: AP11 = 1/11 (position 0), AP40 = 2/40 (positions 1, 2)
    r = kitti_eval(*perfect([[obj("Car", 0), obj("Car", 1), obj("Car", 2)]]))
    assert r["Car"]["3d"]["AP11"]["easy"] == pytest.approx(100 / 11)
    assert r["Car"]["3d"]["AP40"]["easy"] == pytest.approx(5.0)
    assert r["Pedestrian"]["3d"]["AP40"]["easy"] is None  # no valid ground truth


def test_frames_without_detections_or_ground_truth():
    gts, dets = perfect(many_objects("Car", num_frames=4))
    empty_det = det_frame([], [])
    # a missed frame: 40 of 50 easy cars found at precision 1 -> recall 0.8 -> positions 1..32 of 40
    r = kitti_eval(gts + [gts[0]], dets + [empty_det])
    assert r["Car"]["3d"]["AP40"]["easy"] == pytest.approx(100 * 32 / 40)
    r = kitti_eval(gts + [gt_frame([])], dets + [empty_det])  # a frame with nothing at all changes nothing
    assert r == kitti_eval(gts, dets)


def test_detection_under_min_height_is_ignored():
    frames = many_objects("Car")
    short = obj("Car", 30, height_px=30.0)  # 30 px: under easy's 40, above moderate's 25; matches no gt
    r = kitti_eval(*perfect(frames, extra_det=[(0, short, 0.99)]))
    assert r["Car"]["3d"]["AP40"]["easy"] == pytest.approx(100.0)
    assert r["Car"]["3d"]["AP40"]["moderate"] < 99.0  # the same detection is a top-scoring FP there


def test_ground_truth_exactly_at_min_height_is_outside_the_difficulty():
    # devkit: gt height <= 40 px is not easy (a detection is ignored only when strictly under)
    r = kitti_eval(*perfect([[obj("Car", 0, height_px=40.0)]]))
    assert r["Car"]["3d"]["AP11"]["easy"] is None
    assert r["Car"]["3d"]["AP11"]["moderate"] == pytest.approx(100 / 11)


@pytest.mark.parametrize("gt_name,ignored", [("Van", True), ("Truck", False)])
def test_car_detection_on_a_van_is_neither_tp_nor_fp(gt_name, ignored):
    frames = many_objects("Car")
    other = obj(gt_name, 30)
    on_it = dict(other, name="Car")
    r = kitti_eval(*perfect(frames, extra_gt=[(0, other)], extra_det=[(0, on_it, 0.99)]))
    for metric in ("bbox", "bev", "3d"):
        value = r["Car"][metric]["AP40"]["moderate"]
        assert (value == pytest.approx(100.0)) if ignored else (value < 99.0), (metric, value)


@pytest.mark.parametrize("inside", [True, False])
def test_detection_inside_dontcare_is_not_a_false_positive(inside):
    frames = many_objects("Car")
    fake = obj("Car", 30)
    dontcare = dict(obj("DontCare", 30 if inside else 40), boxes=[-1.0, -1.0, -1.0, -1.0, -1.0, -1.0, -10.0])
    r = kitti_eval(*perfect(frames, extra_gt=[(0, dontcare)], extra_det=[(0, fake, 0.99)]))
    value = r["Car"]["3d"]["AP40"]["moderate"]
    assert (value == pytest.approx(100.0)) if inside else (value < 99.0)


def test_bad_input_raises_clear_errors():
    gts, dets = perfect([[obj("Car", 0)]])
    with pytest.raises(ValueError, match="frame 0 ground truth: missing key 'occluded'"):
        kitti_eval([{k: v for k, v in gts[0].items() if k != "occluded"}], dets)
    with pytest.raises(ValueError, match="1 names but 2 rows in 'score'"):
        kitti_eval(gts, [dict(dets[0], score=np.array([0.1, 0.2]))])
    with pytest.raises(ValueError, match="'bbox' contains NaN"):
        kitti_eval(gts, [dict(dets[0], bbox=np.full((1, 4), np.nan))])
    with pytest.raises(ValueError, match="frame 0 detections boxes: box 0 has a size <= 0"):
        kitti_eval(gts, [dict(dets[0], boxes=np.zeros((1, 7)))])
    with pytest.raises(ValueError, match="unknown KITTI classes"):
        KittiEvaluator(["Tram"])
    with pytest.raises(ValueError, match="1 ground-truth frames but 2"):
        kitti_eval(gts, dets * 2)


def test_table_layout():
    r = kitti_eval(*perfect(many_objects("Car")))
    table = format_kitti_table({"PointRCNN": r, "EON-PointRCNN": r}, metric="3d", ap="AP11").splitlines()
    assert "Car (IoU=0.7)" in table[0] and "Pedestrian (IoU=0.5)" in table[0]
    assert table[1].split() == ["Easy", "Moderate", "Hard"] * 3
    assert table[3].split()[:4] == ["PointRCNN", "100.00", "100.00", "100.00"] and table[3].split()[4] == "-"
    assert table[4].split()[0] == "EON-PointRCNN"


REAL = Path(os.environ.get("EON_REAL_DATA", Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "real")) / "kitti"


@pytest.mark.skipif(not (REAL / "training" / "label_2" / "000134.txt").exists(), reason="real KITTI sample not found (set EON_REAL_DATA)")
def test_write_label_2_round_trip_on_real_frame(tmp_path):
    from eon.data.kitti import KittiDataset, read_label

    data = KittiDataset(REAL)
    index = data.frames.index("000134")
    gt = gt_frame_from_annotations(data.frame_annotations(index))
    care = [i for i, n in enumerate(gt["name"]) if n != "DontCare"]
    det = {"name": [gt["name"][i] for i in care], "bbox": gt["bbox"][care], "score": np.linspace(0.9, 0.5, len(care)),
           "boxes": gt["boxes"][care], "alpha": gt["alpha"][care]}
    write_label_2(tmp_path / "000134.txt", det, data.calib(index))
    back, original = read_label(tmp_path / "000134.txt"), read_label(REAL / "training" / "label_2" / "000134.txt")
    assert back.types == det["name"]
    np.testing.assert_allclose(back.location, original.location[care], atol=1e-3)
    np.testing.assert_allclose(back.dims_hwl, original.dims_hwl[care], atol=1e-3)
    np.testing.assert_allclose(np.cos(back.rotation_y - original.rotation_y[care]), 1.0, atol=1e-6)
    # perfect detections on few objects: n valid gt -> n thresholds, AP11 = #{0,4,8,..} < n / 11, AP40 = (n-1)/40
    from eon.data.kitti import difficulty

    levels = difficulty(read_label(REAL / "training" / "label_2" / "000134.txt"))
    r = kitti_eval([gt], [det])
    for cls in ("Car", "Pedestrian", "Cyclist"):
        for d, name in enumerate(DIFFICULTIES):
            n = sum(1 for t, lv in zip(gt["name"], levels) if t == cls and 0 <= lv <= d)
            if n == 0:
                assert r[cls]["3d"]["AP11"][name] is None
            else:
                assert r[cls]["3d"]["AP11"][name] == pytest.approx(len(range(0, n, 4)) / 11 * 100), (cls, name)
                assert r[cls]["3d"]["AP40"][name] == pytest.approx((n - 1) / 40 * 100), (cls, name)


# ---------------------------------------------------------------- loop-by-loop reference


def ref_eval(gts, dets, overlaps, cls, d, min_overlap):
    """The devkit, transcribed with scalar loops: returns (precision [41], aos [41]) or None.

    overlaps[f][j][i]: overlap of detection j with gt i in frame f for the metric evaluated."""
    MIN_H, MAX_O, MAX_T = (40, 25, 25)[d], (0, 1, 2)[d], (0.15, 0.3, 0.5)[d]
    neighbour = {"car": "van", "pedestrian": "person_sitting"}.get(cls.lower())
    frames = []
    for gt, det, ov in zip(gts, dets, overlaps):
        ig_gt, ig_det, dc = [], [], []
        for k, name in enumerate(gt["name"]):
            h = gt["bbox"][k][3] - gt["bbox"][k][1]
            valid = 1 if name.lower() == cls.lower() else 0 if name.lower() == neighbour else -1
            out = gt["occluded"][k] > MAX_O or gt["truncated"][k] > MAX_T or h <= MIN_H
            ig_gt.append(0 if valid == 1 and not out else 1 if valid == 0 or (valid == 1 and out) else -1)
            if name == "DontCare":
                dc.append(gt["bbox"][k])
        for k, name in enumerate(det["name"]):
            h = abs(det["bbox"][k][3] - det["bbox"][k][1])
            ig_det.append(1 if h < MIN_H else 0 if name.lower() == cls.lower() else -1)
        frames.append((gt, det, ig_gt, ig_det, dc, ov))
    num_valid = sum(g.count(0) for _, _, g, _, _, _ in frames)
    if num_valid == 0:
        return None
    scores = []
    for f in frames:
        scores += ref_statistics(*f, min_overlap, None)[4]
    scores.sort(reverse=True)
    thresholds, target = [], 0.0
    for i, s in enumerate(scores):
        left = (i + 1) / num_valid
        right = (i + 2) / num_valid if i + 1 < len(scores) else left
        if right - target < target - left and i + 1 < len(scores):
            continue
        thresholds.append(s)
        target += 1 / 40
    precision, aos = [0.0] * 41, [0.0] * 41
    for t, thr in enumerate(thresholds):
        tp = fp = sim = 0.0
        for f in frames:
            a, b, c, _, _ = ref_statistics(*f, min_overlap, thr)
            tp, fp, sim = tp + a, fp + b, sim + c
        precision[t] = tp / (tp + fp) if tp + fp else 0.0
        aos[t] = sim / (tp + fp) if tp + fp else 0.0
    for t in range(41):
        precision[t], aos[t] = max(precision[t:]), max(aos[t:])
    return precision, aos


def ref_overlap(det, gt, j, i, metric):
    if gt["name"][i] == "DontCare":
        return 0.0
    if metric == "bbox":
        a, b = det["bbox"][j], gt["bbox"][i]
        iw, ih = min(a[2], b[2]) - max(a[0], b[0]), min(a[3], b[3]) - max(a[1], b[1])
        if iw <= 0 or ih <= 0:
            return 0.0
        inter = iw * ih
        return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)
    fn = box_iou_bev if metric == "bev" else box_iou_3d
    return fn(torch.tensor(det["boxes"][j][None]), torch.tensor(gt["boxes"][i][None])).item()


def ref_statistics(gt, det, ig_gt, ig_det, dc, ov, min_overlap, thresh):
    """thresh None: the first pass (highest score wins); else the counting pass at that threshold."""
    compute_fp = thresh is not None
    n_det = len(det["name"])
    assigned = [False] * n_det
    below = [compute_fp and det["score"][j] < thresh for j in range(n_det)]
    tp = fp = fn = 0
    sim, tp_scores = 0.0, []
    for i in range(len(gt["name"])):
        if ig_gt[i] == -1:
            continue
        det_idx, valid, max_ov, took_ignored = -1, -1e7, 0.0, False
        for j in range(n_det):
            if ig_det[j] == -1 or assigned[j] or below[j]:
                continue
            o, s = ov[j][i], det["score"][j]
            if not compute_fp and o > min_overlap and s > valid:
                det_idx, valid = j, s
            elif compute_fp and o > min_overlap and (o > max_ov or took_ignored) and ig_det[j] == 0:
                max_ov, det_idx, valid, took_ignored = o, j, 1, False
            elif compute_fp and o > min_overlap and valid == -1e7 and ig_det[j] == 1:
                det_idx, valid, took_ignored = j, 1, True
        if valid == -1e7 and ig_gt[i] == 0:
            fn += 1
        elif valid != -1e7 and (ig_gt[i] == 1 or ig_det[det_idx] == 1):
            assigned[det_idx] = True
        elif valid != -1e7:
            tp += 1
            tp_scores.append(det["score"][det_idx])
            sim += (1 + math.cos(gt["alpha"][i] - det["alpha"][det_idx])) / 2
            assigned[det_idx] = True
    if compute_fp:
        for j in range(n_det):
            if not (assigned[j] or ig_det[j] != 0 or below[j]):
                fp += 1
        for box in dc:
            for j in range(n_det):
                if assigned[j] or ig_det[j] != 0 or below[j]:
                    continue
                a = det["bbox"][j]
                iw, ih = min(a[2], box[2]) - max(a[0], box[0]), min(a[3], box[3]) - max(a[1], box[1])
                if iw > 0 and ih > 0 and iw * ih / ((a[2] - a[0]) * (a[3] - a[1])) > 0.5:
                    assigned[j] = True
                    fp -= 1
    return tp, fp, sim, fn, tp_scores


def random_frames(seed, num_frames=8):
    rng = random.Random(seed)
    gts, dets = [], []
    for _ in range(num_frames):
        objs, det_objs, scores = [], [], []
        for slot in range(rng.randint(1, 7)):
            name = rng.choice(["Car", "Car", "Pedestrian", "Cyclist", "Van", "Person_sitting", "Misc", "DontCare"])
            o = obj(name, slot, height_px=rng.uniform(20, 70), occluded=rng.randint(0, 2), truncated=rng.uniform(0, 0.5), alpha=rng.uniform(-3, 3))
            objs.append(o)
            for _ in range(rng.randint(0, 2)):
                box = [v + rng.gauss(0, 0.1) for v in o["boxes"]]
                box[3:6] = [abs(v) + 0.1 for v in box[3:6]]
                classes = ["Car", "Pedestrian", "Cyclist"]
                det_name = o["name"] if o["name"] in classes and rng.random() < 0.8 else rng.choice(classes)
                bbox = [v + rng.gauss(0, 4) for v in o["bbox"]]
                det_objs.append(dict(o, name=det_name, bbox=bbox, boxes=box, alpha=o["alpha"] + rng.gauss(0, 0.5)))
                scores.append(round(rng.random(), 2))
        gts.append(gt_frame(objs))
        dets.append(det_frame(det_objs, scores))
    return gts, dets


@pytest.mark.parametrize("seed", [0, 1])
def test_agrees_with_loop_reference(seed):
    gts, dets = random_frames(seed)
    r = kitti_eval(gts, dets)
    overlaps = {
        metric: [
            [[ref_overlap(det, gt, j, i, metric) for i in range(len(gt["name"]))] for j in range(len(det["name"]))]
            for gt, det in zip(gts, dets)
        ]
        for metric in ("bbox", "bev", "3d")
    }
    compared = 0
    for cls, min_overlap in (("Car", 0.7), ("Pedestrian", 0.5), ("Cyclist", 0.5)):
        for d, difficulty in enumerate(DIFFICULTIES):
            for metric in ("bbox", "bev", "3d"):
                ref = ref_eval(gts, dets, overlaps[metric], cls, d, min_overlap)
                if ref is None:
                    assert r[cls][metric]["AP40"][difficulty] is None
                    continue
                precision, aos = ref
                assert abs(r[cls][metric]["AP11"][difficulty] - sum(precision[0::4]) / 11 * 100) < 1e-9
                assert abs(r[cls][metric]["AP40"][difficulty] - sum(precision[1:]) / 40 * 100) < 1e-9
                if metric == "bbox":
                    assert abs(r[cls]["aos"]["AP40"][difficulty] - sum(aos[1:]) / 40 * 100) < 1e-9
                compared += precision[0] > 0
    assert compared >= 6  # enough non-trivial cases
