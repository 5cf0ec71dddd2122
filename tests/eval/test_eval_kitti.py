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

SIZES = {"Car": (4.0, 1.8, 1.5), "Van": (5.0, 2.0, 2.0), "Truck": (8.0, 2.5, 3.0), "Pedestrian": (0.8, 0.6, 1.7),
         "Person_sitting": (0.8, 0.6, 1.2), "Cyclist": (1.8, 0.6, 1.7), "Misc": (1.0, 1.0, 1.0)}


def obj(name, slot, height_px=60.0, occluded=0, truncated=0.0, alpha=0.3):
    """One object in its own slot: camera box at x = 10 * slot (20 m ahead), image box at u = 60 * slot.
    ``location`` is the bottom centre (camera y down), ``dimensions`` h w l, as in label_2."""
    length, width, height = SIZES.get(name, (1.0, 1.0, 1.0))
    return {"name": name, "bbox": [60.0 * slot, 100.0, 60.0 * slot + 50.0, 100.0 + height_px], "truncated": truncated,
            "occluded": occluded, "alpha": alpha, "location": [10.0 * slot, 1.6, 20.0],
            "dimensions": [height, width, length], "rotation_y": 0.1 * slot}


WIDTH = {"bbox": 4, "location": 3, "dimensions": 3}


def gt_frame(objects):
    column = lambda key: np.array([o[key] for o in objects], dtype=np.float64).reshape(len(objects), *([WIDTH[key]] if key in WIDTH else []))  # noqa: E731
    keys = ("bbox", "location", "dimensions", "truncated", "occluded", "alpha", "rotation_y")
    return {"name": [o["name"] for o in objects]} | {k: column(k) for k in keys}


def det_frame(objects, scores):
    out = {k: v for k, v in gt_frame(objects).items() if k not in ("truncated", "occluded")}
    return out | {"score": np.array(scores, dtype=np.float64)}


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


DONTCARE_PLACEHOLDER = {"location": [-1000.0, -1000.0, -1000.0], "dimensions": [-1.0, -1.0, -1.0], "rotation_y": -10.0}


def partly_inside_dontcare(fraction):
    """A DontCare region and a detection of the same height whose image box lies ``fraction`` inside it."""
    dontcare = dict(obj("DontCare", 30), **DONTCARE_PLACEHOLDER)
    x1 = dontcare["bbox"][0] + (1.0 - fraction) * 50.0
    return dontcare, [x1, 100.0, x1 + 50.0, 160.0]


@pytest.mark.parametrize("cls,fraction,ignored", [("Car", 0.75, True), ("Car", 0.65, False),
                                                  ("Pedestrian", 0.55, True), ("Pedestrian", 0.45, False)])
def test_dontcare_ignores_a_false_positive_above_the_class_threshold_in_2d_only(cls, fraction, ignored):
    """The devkit: an unmatched detection inside a DontCare region by more than the class's overlap
    threshold (intersection over the detection's area; 0.7 Car, 0.5 Pedestrian) is no false
    positive in the 2D metric; in BEV/3D it stays a false positive (DontCare's placeholder box)."""
    frames = many_objects(cls)
    dontcare, bbox = partly_inside_dontcare(fraction)
    fake = dict(obj(cls, 31), bbox=bbox)  # no ground truth in 3D there
    r = kitti_eval(*perfect(frames, extra_gt=[(0, dontcare)], extra_det=[(0, fake, 0.99)]))
    value = r[cls]["bbox"]["AP40"]["moderate"]
    assert (value == pytest.approx(100.0)) if ignored else (value < 99.0)
    for metric in ("bev", "3d"):
        assert r[cls][metric]["AP40"]["moderate"] < 99.0, metric


def hand_made_frames():
    """Two frames whose devkit numbers are derived by hand in `test_reproduces_hand_derived_devkit_numbers`.

    Cars 4 m long (h 1.5, w 1.8), rotation_y 0 (length along camera x), 20 m ahead:
    A: easy (60 px); detection shifted 0.69 m along its length, 3D/BEV IoU (4 - 0.69) / (4 + 0.69)
       = 0.70576 > 0.7; its alpha off by pi/2 (orientation similarity 0.5); score 0.9.
    B: exactly 40 px high, so not easy (the devkit's height rule is strict) but moderate;
       detected exactly, score 0.8.
    C: easy; detection shifted 0.72 m, IoU 3.28 / 4.72 = 0.69492 < 0.7 (2D box exact); score 0.7.
    D (frame 1): a DontCare region; a Car detection whose image box lies 0.75 inside it (over its
       own area), far from every ground truth in 3D; score 0.85.
    """
    a, b, c = obj("Car", 0), obj("Car", 1, height_px=40.0), obj("Car", 2)
    for o in (a, b, c):
        o["rotation_y"] = 0.0
    det_a = dict(a, location=[a["location"][0] + 0.69, 1.6, 20.0], alpha=a["alpha"] + math.pi / 2)
    det_c = dict(c, location=[c["location"][0] + 0.72, 1.6, 20.0])
    dontcare, bbox = partly_inside_dontcare(0.75)
    fake = dict(obj("Car", 31), bbox=bbox)
    gts = [gt_frame([a, b, c]), gt_frame([dontcare])]
    dets = [det_frame([det_a, b, det_c], [0.9, 0.8, 0.7]), det_frame([fake], [0.85])]
    return gts, dets


def test_reproduces_hand_derived_devkit_numbers():
    """Car, derived with the devkit's rules (clean_data, compute_statistics, get_thresholds, R11/R40):

    3D moderate: valid gt A, B, C (3). First pass TPs: A (0.9), B (0.8); C's only detection is
    under 0.7. Thresholds from [0.9, 0.8] with 3 gt: both kept. At 0.9: TP 1 FP 0 -> 1; at 0.8:
    TP 2, FP 1 (D: DontCare does not count in 3D) -> 2/3. AP11 = 1/11 = 9.0909 %,
    AP40 = (2/3)/40 = 1.6667 %. 3D easy: valid A, C (B is ignored: at 0.8 it is matched by an
    ignored gt, neither TP nor FP); thresholds [0.9]; AP11 = 1/11, AP40 = 0.
    2D moderate: every image box exact: TPs 0.9, 0.8, 0.7 -> 3 thresholds; D lies 0.75 > 0.7 inside
    the DontCare box, so no FP: precision 1, 1, 1 -> AP11 = 1/11, AP40 = 2/40 = 5 %.
    AOS moderate: similarities 0.5, 1, 1 -> 0.5/1, 1.5/2, 2.5/3 at the thresholds, monotone from the
    right 5/6 everywhere -> AP11 = (5/6)/11 = 7.5758 %, AP40 = 2 (5/6)/40 = 4.1667 %.
    """
    r = kitti_eval(*hand_made_frames())["Car"]
    assert r["3d"]["AP11"]["moderate"] == pytest.approx(100 / 11)
    assert r["3d"]["AP40"]["moderate"] == pytest.approx(100 * (2 / 3) / 40)
    assert r["bev"]["AP40"]["moderate"] == pytest.approx(100 * (2 / 3) / 40)
    assert r["3d"]["AP11"]["easy"] == pytest.approx(100 / 11) and r["3d"]["AP40"]["easy"] == 0.0
    assert r["bbox"]["AP11"]["moderate"] == pytest.approx(100 / 11)
    assert r["bbox"]["AP40"]["moderate"] == pytest.approx(5.0)
    assert r["aos"]["AP11"]["moderate"] == pytest.approx(100 * (5 / 6) / 11)
    assert r["aos"]["AP40"]["moderate"] == pytest.approx(100 * 2 * (5 / 6) / 40)
    assert r["num_gt"] == {"easy": 2, "moderate": 3, "hard": 3}


def test_unknown_alpha_skips_aos_as_the_devkit_does():
    gts, dets = hand_made_frames()
    dets[1] = dict(dets[1], alpha=np.array([-10.0]))
    r = kitti_eval(gts, dets)
    assert all(v is None for ap in ("AP11", "AP40") for v in r["Car"]["aos"][ap].values())
    assert r["Car"]["3d"] == kitti_eval(*hand_made_frames())["Car"]["3d"]  # only AOS changes
    table = format_kitti_table({"m": r}, metric="aos", ap="AP40").splitlines()
    assert table[3].split()[1:4] == ["n/a"] * 3
    assert any(line.startswith("n/a: AOS not evaluated") for line in table)


def test_overlaps_are_computed_in_the_camera_frame_with_a_tilted_calibration():
    """A detection that reaches the pipeline as a lidar box (as every model's does) is scored on its
    camera box, as the devkit scores the label_2 file we write. Under a calibration tilted by
    0.05 rad the same pair of boxes has camera-frame 3D IoU above 0.7 and lidar-frame IoU below."""
    from eon.data.readers.kitti import KittiCalib, camera_to_lidar_boxes
    from eon.geometry.iou import box_iou_3d
    from eon.pipeline import kitti_detection_frame

    tilt = 0.05  # rad, about the camera x axis
    r0 = np.array([[1, 0, 0], [0, math.cos(tilt), -math.sin(tilt)], [0, math.sin(tilt), math.cos(tilt)]])
    velo_to_cam = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, -0.08], [1.0, 0.0, 0.0, -0.27]])
    p2 = np.array([[700.0, 0.0, 600.0, 45.0], [0.0, 700.0, 180.0, 0.0], [0.0, 0.0, 1.0, 0.005]])
    calib = KittiCalib(P2=p2, R0_rect=r0, Tr_velo_to_cam=velo_to_cam)
    gt = dict(obj("Car", 0), location=[2.0, 1.6, 15.0], rotation_y=math.pi / 2)  # length along camera z
    det_camera = dict(gt, location=[2.0, 1.6, 15.68])  # 0.68 m further: IoU 3.32/4.68 = 0.7094
    lidar = camera_to_lidar_boxes(np.array([det_camera["location"]]), np.array([det_camera["dimensions"]]),
                                  np.array([det_camera["rotation_y"]]), calib)
    det = kitti_detection_frame(lidar, [0.9], [0], ["Car"], calib)
    np.testing.assert_allclose(det["location"][0], det_camera["location"], atol=1e-9)
    det["bbox"] = np.array([gt["bbox"]])
    gt_lidar = camera_to_lidar_boxes(np.array([gt["location"]]), np.array([gt["dimensions"]]), np.array([gt["rotation_y"]]), calib)
    lidar_iou = box_iou_3d(torch.tensor(lidar), torch.tensor(gt_lidar)).item()
    assert lidar_iou < 0.7  # what a lidar-frame evaluation would have said: a miss
    r = kitti_eval([gt_frame([gt])], [det], classes=["Car"])
    assert r["Car"]["3d"]["AP11"]["easy"] == pytest.approx(100 / 11)  # the devkit: a hit


def test_dataset_difficulty_and_evaluator_share_one_rule():
    """`eon.data.readers.kitti.difficulty` and the evaluator agree at the boundaries (40/25 px, occlusion,
    truncation): a gt is valid at difficulty d exactly when 0 <= level <= d."""
    from eon.data.readers.kitti import KittiObjects, difficulty

    heights = [25.0, 25.01, 40.0, 40.01, 60.0, 60.0, 60.0, 60.0]
    occluded = [0, 0, 0, 0, 1, 2, 0, 0]
    truncated = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.15, 0.3000001]
    objects = KittiObjects(types=["Car"] * 8, truncated=np.array(truncated), occluded=np.array(occluded),
                           alpha=np.zeros(8), bbox2d=np.array([[0, 100, 50, 100 + h] for h in heights]),
                           dims_hwl=np.tile([1.5, 1.8, 4.0], (8, 1)), location=np.zeros((8, 3)), rotation_y=np.zeros(8))
    levels = difficulty(objects)
    assert levels.tolist() == [-1, 1, 1, 0, 1, 2, 0, 2]
    frames = [obj("Car", k, height_px=h, occluded=o, truncated=t) for k, (h, o, t) in enumerate(zip(heights, occluded, truncated))]
    r = kitti_eval(*perfect([frames]))
    assert [r["Car"]["num_gt"][d] for d in DIFFICULTIES] == [int(((levels >= 0) & (levels <= d)).sum()) for d in range(3)]


def test_bad_input_raises_clear_errors():
    gts, dets = perfect([[obj("Car", 0)]])
    with pytest.raises(ValueError, match="frame 0 ground truth: missing key 'occluded'"):
        kitti_eval([{k: v for k, v in gts[0].items() if k != "occluded"}], dets)
    with pytest.raises(ValueError, match="1 names but 2 rows in 'score'"):
        kitti_eval(gts, [dict(dets[0], score=np.array([0.1, 0.2]))])
    with pytest.raises(ValueError, match="'bbox' contains NaN"):
        kitti_eval(gts, [dict(dets[0], bbox=np.full((1, 4), np.nan))])
    with pytest.raises(ValueError, match=r"frame 0 detections camera boxes \(location, dimensions, rotation_y\): box 0 has a size <= 0"):
        kitti_eval(gts, [dict(dets[0], dimensions=np.zeros((1, 3)))])
    with pytest.raises(ValueError, match="frame 0 ground truth: missing key 'location'"):
        kitti_eval([{k: v for k, v in gts[0].items() if k != "location"}], dets)
    with pytest.raises(ValueError, match="unknown KITTI classes"):
        KittiEvaluator(["Tram"])
    with pytest.raises(ValueError, match="1 ground-truth frames but 2"):
        kitti_eval(gts, dets * 2)


def test_dontcare_detections_with_placeholder_sizes_are_skipped_as_the_devkit_does():
    gts, dets = perfect(many_objects("Car"))
    before = kitti_eval(gts, dets)
    placeholder = {"name": ["DontCare"], "bbox": np.array([[0.0, 0.0, 50.0, 50.0]]), "score": np.array([0.9]),
                   "alpha": np.array([-10.0]), "location": np.full((1, 3), -1000.0),
                   "dimensions": np.full((1, 3), -1.0), "rotation_y": np.array([-10.0])}
    with_dontcare = [{k: (list(v) + placeholder[k] if k == "name" else np.concatenate([np.asarray(v), placeholder[k]]))
                      if k in placeholder else v for k, v in det.items()} for det in dets]
    assert kitti_eval(gts, with_dontcare) == before  # it crashed: "box 1 has a size <= 0"


def test_the_loose_overlap_set_counts_a_box_that_misses_the_strict_one():
    gts, dets = perfect([[obj("Car", 0)] for _ in range(41)])
    for det in dets:  # shifted along its length: BEV / 3D IoU 0.6, below Car's 0.7 and above 0.5
        det["location"] = det["location"] + np.array([[0.25 * det["dimensions"][0, 2], 0.0, 0.0]])
    r = kitti_eval(gts, dets)["Car"]
    assert r["3d"]["AP40"]["easy"] == 0.0 and r["bev"]["AP40"]["easy"] == 0.0
    assert r["3d_loose"]["AP40"]["easy"] == pytest.approx(100.0) and r["bev_loose"]["AP11"]["easy"] == pytest.approx(100.0)
    assert "Car (IoU=0.5)" in format_kitti_table({"m": kitti_eval(gts, dets)}, "3d_loose", "AP40").splitlines()[0]


def test_table_layout():
    r = kitti_eval(*perfect(many_objects("Car")))
    table = format_kitti_table({"PointRCNN": r, "EON-PointRCNN": r}, metric="3d", ap="AP11").splitlines()
    assert "Car (IoU=0.7)" in table[0] and "Pedestrian (IoU=0.5)" in table[0]
    assert table[1].split() == ["Easy", "Moderate", "Hard"] * 3
    assert table[3].split()[:4] == ["PointRCNN", "100.00", "100.00", "100.00"]
    assert table[3].split()[4:6] == ["no", "gt"]  # Pedestrian has no ground truth: said, not a dash
    assert any(line.startswith("no gt: the class has no valid ground truth") for line in table)
    assert table[4].split()[0] == "EON-PointRCNN"
    counts = r["Car"]["num_gt"]
    assert table[5].split() == ["gt", "objects", *(str(counts[d]) for d in ("easy", "moderate", "hard")), *["0"] * 6]


REAL = Path(os.environ.get("EON_REAL_DATA", Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "real")) / "kitti"


@pytest.mark.skipif(not (REAL / "training" / "label_2" / "000134.txt").exists(), reason="real KITTI sample not found (set EON_REAL_DATA)")
def test_write_label_2_round_trip_on_real_frame(tmp_path):
    from eon.data.readers.kitti import KittiDataset, read_label

    data = KittiDataset(REAL)
    index = data.frames.index("000134")
    gt = gt_frame_from_annotations(data.frame_annotations(index))
    care = [i for i, n in enumerate(gt["name"]) if n != "DontCare"]
    det = {"name": [gt["name"][i] for i in care], "bbox": gt["bbox"][care], "score": np.linspace(0.9, 0.5, len(care)),
           "alpha": gt["alpha"][care], **{k: gt[k][care] for k in ("location", "dimensions", "rotation_y")}}
    write_label_2(tmp_path / "000134.txt", det)
    back, original = read_label(tmp_path / "000134.txt"), read_label(REAL / "training" / "label_2" / "000134.txt")
    assert back.types == det["name"]
    np.testing.assert_allclose(back.location, original.location[care], atol=1e-3)
    np.testing.assert_allclose(back.dims_hwl, original.dims_hwl[care], atol=1e-3)
    np.testing.assert_allclose(np.cos(back.rotation_y - original.rotation_y[care]), 1.0, atol=1e-6)
    # perfect detections on few objects: n valid gt -> n thresholds, AP11 = #{0,4,8,..} < n / 11, AP40 = (n-1)/40
    from eon.data.readers.kitti import difficulty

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


def ref_eval(gts, dets, overlaps, cls, d, min_overlap, metric):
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
        scores += ref_statistics(*f, min_overlap, None, metric)[4]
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
            a, b, c, _, _ = ref_statistics(*f, min_overlap, thr, metric)
            tp, fp, sim = tp + a, fp + b, sim + c
        precision[t] = tp / (tp + fp) if tp + fp else 0.0
        aos[t] = sim / (tp + fp) if tp + fp else 0.0
    for t in range(41):
        precision[t], aos[t] = max(precision[t:]), max(aos[t:])
    return precision, aos


def ref_footprint(location, dimensions, ry):
    """The devkit's BEV corners of a camera box: R_y(ry) applied to (+-l/2, +-w/2) in the x-z plane."""
    (_, w, l), (x, _, z) = dimensions, location
    corners = [(l / 2, w / 2), (-l / 2, w / 2), (-l / 2, -w / 2), (l / 2, -w / 2)]
    return [(x + math.cos(ry) * cx + math.sin(ry) * cz, z - math.sin(ry) * cx + math.cos(ry) * cz) for cx, cz in corners]


def ref_clip_area(subject, clip):
    """Area of convex polygon ``subject`` clipped by convex polygon ``clip`` (Sutherland-Hodgman, shoelace)."""
    def side(p, a, b):
        return (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])

    def signed_area(poly):
        return sum(poly[m][0] * poly[(m + 1) % len(poly)][1] - poly[(m + 1) % len(poly)][0] * poly[m][1] for m in range(len(poly))) / 2

    orientation = 1.0 if signed_area(clip) > 0 else -1.0  # inside = left of every edge of a counter-clockwise clip
    out = subject
    for k in range(len(clip)):
        a, b = clip[k], clip[(k + 1) % len(clip)]
        points, out = out, []
        for m in range(len(points)):
            p, q = points[m], points[(m + 1) % len(points)]
            sp, sq = orientation * side(p, a, b), orientation * side(q, a, b)
            if sp >= 0:
                out.append(p)
            if sp * sq < 0:
                t = sp / (sp - sq)
                out.append((p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])))
        if not out:
            return 0.0
    return abs(signed_area(out))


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
    # camera frame, as the devkit: BEV in the x-z plane, height along y (boxes span [y - h, y])
    (hd, wd, ld), (hg, wg, lg) = det["dimensions"][j], gt["dimensions"][i]
    inter = ref_clip_area(ref_footprint(det["location"][j], det["dimensions"][j], det["rotation_y"][j]),
                          ref_footprint(gt["location"][i], gt["dimensions"][i], gt["rotation_y"][i]))
    if metric == "bev":
        return inter / (ld * wd + lg * wg - inter)
    yd, yg = det["location"][j][1], gt["location"][i][1]
    inter *= max(0.0, min(yd, yg) - max(yd - hd, yg - hg))
    return inter / (ld * wd * hd + lg * wg * hg - inter)


def ref_statistics(gt, det, ig_gt, ig_det, dc, ov, min_overlap, thresh, metric):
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
        for box in dc if metric == "bbox" else []:  # BEV/3D: DontCare's placeholder box overlaps nothing
            for j in range(n_det):
                if assigned[j] or ig_det[j] != 0 or below[j]:
                    continue
                a = det["bbox"][j]
                iw, ih = min(a[2], box[2]) - max(a[0], box[0]), min(a[3], box[3]) - max(a[1], box[1])
                if iw > 0 and ih > 0 and iw * ih / ((a[2] - a[0]) * (a[3] - a[1])) > min_overlap:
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
                location = [v + rng.gauss(0, 0.1) for v in o["location"]]
                dimensions = [abs(v + rng.gauss(0, 0.1)) + 0.1 for v in o["dimensions"]]
                rotation_y = o["rotation_y"] + rng.gauss(0, 0.1)
                classes = ["Car", "Pedestrian", "Cyclist"]
                det_name = o["name"] if o["name"] in classes and rng.random() < 0.8 else rng.choice(classes)
                bbox = [v + rng.gauss(0, 4) for v in o["bbox"]]
                det_objs.append(dict(o, name=det_name, bbox=bbox, location=location, dimensions=dimensions,
                                     rotation_y=rotation_y, alpha=o["alpha"] + rng.gauss(0, 0.5)))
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
                ref = ref_eval(gts, dets, overlaps[metric], cls, d, min_overlap, metric)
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
