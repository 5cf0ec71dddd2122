"""Indoor evaluator: VOC AP, VoteNet matching rules, batch input, tables, and a brute-force reference."""

import json
import math
import random

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from eon.eval.indoor import IndoorEvaluator, average_precision_voc, format_methods_table, format_table
from eon.geometry.iou import box_iou_3d

CLASSES = ("chair", "table", "sofa")


def box(x, y=0.0, z=0.0, dx=2.0, dy=2.0, dz=2.0, yaw=0.0):
    return [x, y, z, dx, dy, dz, yaw]


def scene(det_boxes, scores, det_labels, gt_boxes, gt_labels):
    pred = {
        "boxes": torch.tensor(det_boxes, dtype=torch.float64).reshape(-1, 7),
        "scores": torch.tensor(scores, dtype=torch.float64),
        "labels": torch.tensor(det_labels),
    }
    gt = {"boxes": torch.tensor(gt_boxes, dtype=torch.float64).reshape(-1, 7), "labels": torch.tensor(gt_labels)}
    return pred, gt


def evaluate(scenes, **kwargs):
    ev = IndoorEvaluator(CLASSES, **kwargs)
    ev.update([p for p, _ in scenes], [g for _, g in scenes])
    return ev.compute()


def test_average_precision_voc_hand_values():
    # envelope: precision 1 up to recall 0.5, then 2/3 up to recall 1
    assert average_precision_voc(np.array([0.5, 0.5, 1.0]), np.array([1.0, 0.5, 2 / 3])) == pytest.approx(5 / 6, abs=1e-15)
    assert average_precision_voc(np.array([0.0, 0.5]), np.array([0.0, 0.5])) == pytest.approx(0.25, abs=1e-15)
    assert average_precision_voc(np.zeros(0), np.zeros(0)) == 0.0


def test_perfect_predictions_give_ap_one():
    gts = [box(0), box(5), box(10, yaw=0.7)]
    s = [scene(gts, [0.9, 0.8, 0.7], [0, 1, 2], gts, [0, 1, 2]), scene(gts[:2], [0.5, 0.6], [2, 2], gts[:2], [2, 2])]
    r = evaluate(s)
    for t in ("0.25", "0.5"):
        assert r[f"AP@{t}"] == {c: pytest.approx(1.0) for c in CLASSES}
        assert r[f"mAP@{t}"] == pytest.approx(1.0) and r[f"AR@{t}"] == pytest.approx(1.0)


def test_duplicate_detection_is_false_positive():
    # sorted: TP (A), FP (duplicate of A), TP (B) -> recall .5 .5 1, precision 1 .5 2/3 -> AP 5/6
    r = evaluate([scene([box(0), box(0), box(5)], [0.9, 0.8, 0.7], [0, 0, 0], [box(0), box(5)], [0, 0])])
    assert r["AP@0.25"]["chair"] == pytest.approx(5 / 6, abs=1e-12)
    assert r["Recall@0.25"]["chair"] == 1.0


def test_best_gt_taken_means_false_positive_even_if_another_gt_overlaps():
    # gt A at x=0 and B at x=0.5; detection 2 at x=0.2 overlaps both above 0.25 but A best -> FP
    det = [box(0), box(0.2)]
    gt = [box(0), box(0.5)]
    ious = box_iou_3d(torch.tensor(det, dtype=torch.float64), torch.tensor(gt, dtype=torch.float64))
    assert ious[1, 0] > ious[1, 1] > 0.25
    r = evaluate([scene(det, [0.9, 0.8], [0, 0], gt, [0, 0])])
    assert r["AP@0.25"]["chair"] == pytest.approx(0.5, abs=1e-12)  # recall .5 .5, precision 1 .5


@pytest.mark.parametrize("det_size,iou", [((2.0, 1.0, 2.0), 0.5), ((1.0, 1.0, 2.0), 0.25)])
def test_iou_equal_to_threshold_is_not_a_match(det_size, iou):
    det = [box(0, dx=det_size[0], dy=det_size[1], dz=det_size[2])]  # nested in the gt: exact IoU
    gt = [box(0)]
    assert box_iou_3d(torch.tensor(det, dtype=torch.float64), torch.tensor(gt, dtype=torch.float64)).item() == iou
    r = evaluate([scene(det, [0.9], [0], gt, [0])], iou_thresholds=(iou - 0.01, iou))
    assert r[f"AP@{iou - 0.01:g}"]["chair"] == 1.0
    assert r[f"AP@{iou:g}"]["chair"] == 0.0


def test_class_without_ground_truth_is_excluded_and_json_null():
    # chair perfect, table has gt but no detection (AP 0), sofa has only a prediction (no gt): excluded
    r = evaluate([scene([box(0), box(9)], [0.9, 0.9], [0, 2], [box(0), box(5)], [0, 1])])
    assert r["AP@0.25"] == {"chair": 1.0, "table": 0.0, "sofa": None}
    assert r["mAP@0.25"] == pytest.approx(0.5) and r["AR@0.25"] == pytest.approx(0.5)
    assert json.loads(json.dumps(r))["AP@0.5"]["sofa"] is None
    assert evaluate([scene([box(0)], [0.5], [0], [], [])])["mAP@0.25"] is None


def test_score_order_matters():
    det, gt = [box(20), box(0)], [box(0)]
    assert evaluate([scene(det, [0.9, 0.1], [0, 0], gt, [0])])["AP@0.25"]["chair"] == pytest.approx(0.5)
    assert evaluate([scene(det, [0.1, 0.9], [0, 0], gt, [0])])["AP@0.25"]["chair"] == pytest.approx(1.0)


def test_operating_point_is_the_threshold_of_best_f1():
    # 3 gt over two classes and scenes; by score: TP, TP, FP, FP, FP, TP
    # F1 after k kept = 2 TP / (k + 3): .5, .8, .67, .57, .5, .67 -> keep 2, threshold 0.8
    first = scene([box(0), box(40), box(60)], [0.9, 0.7, 0.5], [0, 0, 1], [box(0)], [0])
    second = scene([box(5), box(80), box(10)], [0.8, 0.6, 0.1], [1, 1, 2], [box(5), box(10)], [1, 2])
    ev = IndoorEvaluator(CLASSES)
    ev.update(*zip(first, second))
    point = ev.operating_point(0.25)
    assert point == {"threshold": 0.8, "precision": 1.0, "recall": pytest.approx(2 / 3), "f1": pytest.approx(0.8)}
    nothing = IndoorEvaluator(CLASSES)
    nothing.update(*zip(scene([], [], [], [box(0)], [0])))
    assert nothing.operating_point()["threshold"] == 1.0  # no detection: keep none


def test_injected_iou_function_is_used():
    calls = []

    def iou_fn(a, b):
        calls.append((a.shape[0], b.shape[0]))
        return torch.full((a.shape[0], b.shape[0]), 0.3, dtype=a.dtype)

    r = evaluate([scene([box(100)], [0.9], [0], [box(0)], [0])], iou_fn=iou_fn)
    assert calls == [(1, 1)]
    assert r["AP@0.25"]["chair"] == 1.0 and r["AP@0.5"]["chair"] == 0.0


def test_update_batch_matches_update():
    gen = torch.Generator().manual_seed(0)
    B, D, K = 3, 6, 4
    gt_boxes = torch.cat([torch.rand(B, K, 3, generator=gen) * 4, 0.5 + torch.rand(B, K, 3, generator=gen), torch.rand(B, K, 1, generator=gen)], -1)
    det_boxes = torch.cat([gt_boxes, gt_boxes[:, :2] + 0.1], 1)
    td = TensorDict(
        {
            ("detection", "boxes"): det_boxes,
            ("detection", "scores"): torch.rand(B, D, generator=gen),
            ("detection", "labels"): torch.randint(0, 3, (B, D), generator=gen),
            ("detection", "mask"): torch.rand(B, D, generator=gen) > 0.2,
            ("gt", "boxes"): gt_boxes,
            ("gt", "labels"): torch.randint(0, 3, (B, K), generator=gen),
            ("gt", "mask"): torch.tensor([[True, True, True, False]] * B),
        },
        batch_size=[B],
    )
    batched = IndoorEvaluator(CLASSES)
    batched.update_batch(td)
    listed = IndoorEvaluator(CLASSES)
    for b in range(B):
        m, g = td["detection", "mask"][b], td["gt", "mask"][b]
        listed.update(
            [{"boxes": det_boxes[b][m], "scores": td["detection", "scores"][b][m], "labels": td["detection", "labels"][b][m]}],
            [{"boxes": gt_boxes[b][g], "labels": td["gt", "labels"][b][g]}],
        )
    assert batched.num_scenes == B and batched.compute() == listed.compute()


def test_bad_input_raises_clear_errors():
    ev = IndoorEvaluator(CLASSES)
    p, g = scene([box(0)], [0.5], [0], [box(0)], [0])
    with pytest.raises(ValueError, match="scene 0 prediction boxes.*NaN"):
        ev.update([{**p, "boxes": torch.full((1, 7), float("nan"))}], [g])
    with pytest.raises(ValueError, match="unknown class label 7"):
        ev.update([p], [{**g, "labels": torch.tensor([7])}])
    with pytest.raises(ValueError, match="scores contain NaN"):
        ev.update([{**p, "scores": torch.tensor([float("inf")])}], [g])
    with pytest.raises(ValueError, match="1 boxes but 2 labels"):
        ev.update([p], [{**g, "labels": torch.tensor([0, 1])}])
    with pytest.raises(ValueError, match="missing"):
        ev.update([{"boxes": p["boxes"]}], [g])
    with pytest.raises(ValueError, match="one each per scene"):
        ev.update([p, p], [g])


def test_tables_layout():
    r = evaluate([scene([box(0)], [0.9], [0], [box(0), box(5)], [0, 1])])
    table = format_table(r, ["sofa", "table", "chair"], method="EON")
    lines = table.splitlines()
    assert lines[0].split() == ["Method", "sofa", "table", "chair", "mAP"]
    assert lines[2].split() == ["EON", "AP@0.25", "-", "0.0", "100.0", "50.0"]
    assert lines[3].split()[:2] == ["EON", "AP@0.5"]
    both = format_methods_table({"VoteNet": r, "EON-VoteNet": r}, CLASSES, iou_threshold=0.5)
    assert [line.split()[0] for line in both.splitlines()[2:]] == ["VoteNet", "EON-VoteNet"]
    assert both.splitlines()[0].split()[-1] == "mAP"


# ---------------------------------------------------------------- brute-force reference


def reference_ap(scenes, class_id, threshold):
    """Plain-loop VoteNet matching and AP as the integral of the interpolated-precision step function."""
    dets = []  # (-score, insertion order, scene, box)
    num_gt, order = 0, 0
    for s, (pred, gt) in enumerate(scenes):
        num_gt += sum(1 for lab in gt["labels"].tolist() if lab == class_id)
        for b, sc, lab in zip(pred["boxes"], pred["scores"].tolist(), pred["labels"].tolist()):
            if lab == class_id:
                dets.append((-sc, order, s, b))
                order += 1
    if num_gt == 0:
        return None
    dets.sort(key=lambda d: (d[0], d[1]))
    used = set()
    tp = fp = 0
    points = []  # (recall, precision)
    for _, _, s, b in dets:
        gt = scenes[s][1]
        best, best_j = -math.inf, None
        for j, (g, lab) in enumerate(zip(gt["boxes"], gt["labels"].tolist())):
            if lab != class_id:
                continue
            iou = box_iou_3d(b[None], g[None]).item()
            if iou > best:
                best, best_j = iou, j
        if best_j is not None and best > threshold and (s, best_j) not in used:
            used.add((s, best_j))
            tp += 1
        else:
            fp += 1
        points.append((tp / num_gt, tp / (tp + fp)))
    levels = sorted({r for r, _ in points if r > 0})
    ap, previous = 0.0, 0.0
    for level in levels:
        ap += (level - previous) * max(p for r, p in points if r >= level)
        previous = level
    return ap


def random_scenes(seed, num_scenes=6):
    rng = random.Random(seed)
    scenes = []
    for _ in range(num_scenes):
        gt_boxes, gt_labels, det_boxes, scores, det_labels = [], [], [], [], []
        for _ in range(rng.randint(0, 6)):
            center = [rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0, 0.5)]  # crowded: boxes overlap
            g = center + [rng.uniform(0.3, 1.5) for _ in range(3)] + [rng.uniform(-math.pi, math.pi)]
            gt_boxes.append(g)
            gt_labels.append(rng.randrange(2))
            for _ in range(rng.randint(0, 3)):  # noisy copies, sometimes with the wrong class
                det_boxes.append([v + rng.gauss(0, 0.05) * (v if 3 <= i < 6 else 1.0) for i, v in enumerate(g)])
                det_labels.append(gt_labels[-1] if rng.random() < 0.8 else rng.randrange(3))
        for _ in range(rng.randint(0, 3)):  # clutter
            det_boxes.append([rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(0, 1), 1.0, 1.0, 1.0, rng.uniform(-3, 3)])
            det_labels.append(rng.randrange(3))
        scores = [round(rng.random(), 1) for _ in det_boxes]  # rounding makes score ties
        scenes.append(scene(det_boxes, scores, det_labels, gt_boxes, gt_labels))
    return scenes


@pytest.mark.parametrize("seed", [2, 4, 6])  # 2 and 4 exercise the "best gt taken -> FP" rule
def test_agrees_with_brute_force_reference(seed):
    scenes = random_scenes(seed)
    r = evaluate(scenes)
    checked = 0
    for t in (0.25, 0.5):
        for c, name in enumerate(CLASSES):
            ref = reference_ap(scenes, c, t)
            got = r[f"AP@{t:g}"][name]
            if ref is None:
                assert got is None
            else:
                assert abs(got - ref) < 1e-9, (t, name, got, ref)
                checked += 1
    assert checked >= 4
