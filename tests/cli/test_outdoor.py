"""Outdoor end to end: `eon eval` with the KITTI protocol, `eon verify` on streets, `eon predict`
on a real KITTI frame (JSON + label_2), and the lidar left/right flip."""

import json
import math

import numpy as np
import pytest
import torch
from torch import nn

from eon.cli import main
from eon.data.readers.kitti import KITTI_CLASSES, camera_to_lidar_boxes, read_calib, read_label
from eon.data.synthetic.street import ProceduralStreet
from eon.data.transforms import RandomFlip
from eon.eval.kitti import gt_frame_from_annotations, kitti_eval
from eon.experiment import load_experiment, scene_transform
from eon.geometry.boxes import box_corners, points_in_boxes
from eon.pipeline import annotated_dataset, eval_datasets, evaluate, kitti_detection_frame, train
from eon.verify import probe_batch

CONFIG = "street_eon_pointrcnn"
# a street model small enough for a CPU test: 1024 points, 4 tiny SA layers, 8 RoIs
TINY_STREET = [
    "data.num_points=1024", "data.max_objects=24", "data.street.num_train_scenes=2", "data.street.num_val_scenes=2",
    "model.pointnet2.npoints=[256,64,32,16]", "model.pointnet2.radii=[1.0,2.0,4.0,8.0]",
    "model.pointnet2.nsamples=[8,8,8,8]", "model.pointnet2.sa_channels=[[8,16],[16,16],[16,32],[32,32]]",
    "model.pointnet2.fp_channels=[[32],[16],[16]]", "model.seed_head_channels=[16]", "model.point_head_channels=[16]",
    "model.num_candidates=64", "model.num_rois=8", "model.pool_points=32", "model.refinement.npoints=[16]",
    "model.refinement.radii=[0.5]", "model.refinement.nsamples=[8]", "model.refinement.sa_channels=[[16,16]]",
    "model.refinement.global_channels=[32]", "model.refinement.xyz_channels=16", "model.refinement.head_channels=[16]",
    "train.batch_size=2", "train.epochs=1",
]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One training step (= one epoch: 2 scenes, batch 2), which evaluates at the epoch's end."""
    root = tmp_path_factory.mktemp("outdoor")
    train(load_experiment(CONFIG, TINY_STREET), root / "run")
    return root / "run"


def test_training_evaluates_with_the_kitti_protocol(run):
    record = json.loads((run / "eval.jsonl").read_text().splitlines()[-1])
    summary = record["results"]["val"]
    assert set(summary) == {f"{c}/3d_R{r}_moderate" for c in KITTI_CLASSES for r in (11, 40)} | {"mAP/3d_R40_moderate"}


def test_eval_prints_the_kitti_table_and_writes_json(run, tmp_path, capsys):
    out = tmp_path / "eval.json"
    code = main(["eval", CONFIG, *TINY_STREET, "--checkpoint", str(run / "checkpoints" / "last.pt"), "--out", str(out)])
    text = capsys.readouterr().out
    assert code == 0
    assert "street_eon_pointrcnn on procedural_street/val (2 scenes)" in text
    for title in ("3d AP11", "3d AP40", "bev AP40", "aos AP40"):
        assert title in text
    assert "Car (IoU=0.7)" in text and "Pedestrian (IoU=0.5)" in text and "\neon_pointrcnn " in text
    results = json.loads(out.read_text())["val"]
    assert set(results) == set(KITTI_CLASSES)
    assert set(results["Car"]) == {"bbox", "bev", "3d", "aos", "bev_loose", "3d_loose", "num_gt"}
    assert set(results["Car"]["3d"]["AP40"]) == {"easy", "moderate", "hard"}


def perfect_ap(num_gt: int, ap: str) -> float:
    """The AP (percent) the KITTI protocol gives detections that are exactly the ``num_gt`` valid
    ground-truth objects: precision 1 at the first min(num_gt, 41) of the 41 recall positions (one
    score threshold per true positive, `get_thresholds`) and 0 after them (the devkit's rule, see
    eon/eval/kitti.py), so AP|R40 = 100 (n - 1) / 40 and AP|R11 = 100 (number of the positions
    0, 4, ..., 40 below n) / 11: 100 only from 41 objects on, 0 (R40) for a single one."""
    positions = range(0, 41, 4) if ap == "AP11" else range(1, 41)
    return 100.0 * sum(p < min(num_gt, 41) for p in positions) / len(positions)


def assert_perfect(results: dict, metrics=("3d",)) -> None:
    """Every class and difficulty with valid ground truth scores `perfect_ap` (None without). The
    tolerance is float rounding only: precision is exactly 1.0 or 0.0 at every position, so the AP
    is a sum of ones / 11 or 40 * 100 (error ~1e-14), while one true positive lost costs 2.5 (R40)
    and a false positive above a true positive's score pulls a precision below 1."""
    checked = 0
    for cls, by_metric in results.items():
        for difficulty, n in by_metric["num_gt"].items():
            for metric in metrics:
                for ap in ("AP11", "AP40"):
                    got = by_metric[metric][ap][difficulty]
                    if n == 0:
                        assert got is None, (cls, metric, ap, difficulty, got)
                        continue
                    expected = perfect_ap(n, ap)
                    assert got == pytest.approx(expected, abs=1e-9), (cls, metric, ap, difficulty, n, got, expected)
                    checked += 1
    assert checked, "no class had valid ground truth"


class GroundTruthDetector(nn.Module):
    """Detects exactly the ground truth (scores 1, 0.99, ...): an oracle for the evaluation path."""

    def __init__(self):
        super().__init__()
        self.dummy = nn.Parameter(torch.zeros(()))

    def forward(self, batch):
        gt = batch["gt"]
        batch["detection", "boxes"] = gt["boxes"]
        batch["detection", "labels"] = gt["labels"]
        batch["detection", "mask"] = gt["mask"]
        batch["detection", "scores"] = 1.0 - 0.01 * torch.arange(gt["boxes"].shape[1]).expand_as(gt["mask"]).float()
        return batch


def test_ground_truth_detections_score_like_the_annotations_themselves():
    """evaluate() (gt from frame_annotations, 2D boxes and alpha projected by the calib) agrees
    with kitti_eval fed the annotation's own 2D boxes and alpha as detections."""
    config = load_experiment(CONFIG, TINY_STREET)
    dataset = eval_datasets(config)["val"]
    results = evaluate(GroundTruthDetector(), dataset, config)
    streets = annotated_dataset(dataset)
    assert isinstance(streets, ProceduralStreet)
    gt_frames, det_frames = [], []
    for i in range(len(dataset)):
        frame = streets.frame_annotations(i)
        gt = gt_frame_from_annotations(frame)
        gt_frames.append(gt)
        det_frames.append({**gt, "score": 1.0 - 0.01 * np.arange(len(gt["name"]))})
        projected = kitti_detection_frame(frame.lidar_boxes, det_frames[-1]["score"],
                                          [KITTI_CLASSES.index(t) for t in frame.objects.types], KITTI_CLASSES,
                                          streets.calib(i))
        np.testing.assert_allclose(projected["bbox"], frame.objects.bbox2d, atol=1e-3)
        np.testing.assert_allclose(np.cos(projected["alpha"] - frame.objects.alpha), 1.0, atol=1e-6)
    assert results == kitti_eval(gt_frames, det_frames)
    # the oracle's boxes, 2D boxes and alpha are the annotation's: the protocol's ceiling everywhere
    assert results["Car"]["num_gt"]["moderate"] >= 2  # so AP|R40 moderate is above 0 (see perfect_ap)
    assert_perfect(results, metrics=("bbox", "bev", "3d", "aos"))


def test_kitti_frame_ground_truth_is_found(real_data_dir):
    config = load_experiment("kitti_eon_pointrcnn", [*TINY_STREET, f"data.root={real_data_dir / 'kitti'}"])
    dataset = eval_datasets(config)["val"]
    results = evaluate(GroundTruthDetector(), dataset, config)
    # the oracle's 3D boxes are exact: every Car / Pedestrian / Cyclist in the frame is found, so
    # BEV and 3D AP are the protocol's ceiling (its 2D boxes are projections, not label_2's own:
    # 2D AP and AOS may be lower)
    assert all(results[cls]["num_gt"]["hard"] > 0 for cls in KITTI_CLASSES)
    assert_perfect(results, metrics=("bev", "3d"))


def test_verify_passes_for_eon_pointrcnn_and_fails_for_pointrcnn(capsys):
    assert main(["verify", CONFIG, *TINY_STREET, "--scenes", "1"]) == 0
    assert "PASS" in capsys.readouterr().out
    assert main(["verify", "street_pointrcnn", *TINY_STREET, "--scenes", "1"]) == 1
    assert "FAIL" in capsys.readouterr().out


def test_probe_batch_is_streets():
    batch = probe_batch(load_experiment(CONFIG, TINY_STREET), 1)
    assert batch["points"].shape == (1, 1024, 3) and batch["point_features"].shape == (1, 1024, 1)
    assert batch["gt", "mask"].any()


def test_predict_on_a_kitti_frame_writes_lidar_json_and_label_2(run, real_data_dir, tmp_path):
    kitti = real_data_dir / "kitti" / "training"
    velodyne, calib = kitti / "velodyne" / "000134.bin", kitti / "calib" / "000134.txt"
    out, labels = tmp_path / "pred.json", tmp_path / "label_2"
    code = main(["predict", "--checkpoint", str(run / "checkpoints" / "last.pt"), str(velodyne), "--features", "1",
                 "--calib", str(calib), "--label-2", str(labels), "--out", str(out), "--score-threshold", "0"])
    assert code == 0
    doc = json.loads(out.read_text())
    assert doc["frame"] == "lidar (x forward, y left, z up)" and doc["label_2"] == str(labels / "000134.txt")
    assert doc["boxes"], "an untrained model still proposes boxes"
    assert all(b["label"] in KITTI_CLASSES and b["center"][0] > 0 for b in doc["boxes"])  # in front of the car

    objects = read_label(labels / "000134.txt")
    assert 0 < len(objects.types) <= len(doc["boxes"])
    assert (objects.bbox2d[:, 2] > objects.bbox2d[:, 0]).all() and (objects.bbox2d[:, 2] <= 1242).all()
    # the label_2 camera boxes map back onto JSON boxes (4 decimals in the file)
    back = camera_to_lidar_boxes(objects.location, objects.dims_hwl, objects.rotation_y, read_calib(calib))
    json_boxes = np.array([b["center"] + b["size"] + [b["yaw"]] for b in doc["boxes"]])
    for box, name in zip(back, objects.types):
        diff = np.abs(json_boxes - box)
        diff[:, 6] = np.abs((json_boxes[:, 6] - box[6] + math.pi) % (2 * math.pi) - math.pi)
        match = int(diff.max(1).argmin())
        assert diff[match].max() < 5e-3 and doc["boxes"][match]["label"] == name


def test_label_2_needs_a_calib(run, real_data_dir, tmp_path, capsys):
    lonely = tmp_path / "velodyne" / "000134.bin"
    lonely.parent.mkdir()
    lonely.write_bytes((real_data_dir / "kitti" / "training" / "velodyne" / "000134.bin").read_bytes())
    code = main(["predict", "--checkpoint", str(run / "checkpoints" / "last.pt"), str(lonely), "--label-2",
                 str(tmp_path / "labels")])
    err = capsys.readouterr().err
    assert code == 2 and "--label-2 needs the frame's calib; pass --calib FILE" in err


def test_y_flip_mirrors_points_and_boxes_and_keeps_foreground_inside():
    scene = ProceduralStreet("val", 1, seed=3)[0]
    flipped = RandomFlip(p=1.0, axis="y")(scene)
    mirror = torch.tensor([1.0, -1.0, 1.0])
    assert torch.equal(flipped["points"], scene["points"] * mirror)
    boxes = flipped["gt", "boxes"]
    # the flipped box has the mirrored corners (as a set: the mirror reverses their order)
    expected = box_corners(scene["gt", "boxes"]) * mirror
    got = box_corners(boxes)
    assert torch.cdist(got, expected).min(dim=2).values.max() < 1e-4
    instance = flipped["instance"]
    fg = instance >= 0
    inside = points_in_boxes(flipped["points"][fg], boxes)
    assert inside[torch.arange(int(fg.sum())), instance[fg]].all()
    twice = RandomFlip(p=1.0, axis="y")(flipped)
    assert torch.equal(twice["points"], scene["points"])
    with pytest.raises(ValueError, match="axis must be 'x' or 'y'"):
        RandomFlip(axis="z")


def test_outdoor_training_transform_flips_left_right():
    config = load_experiment(CONFIG)
    flips = [t for t in scene_transform(config.data, train=True).transforms if isinstance(t, RandomFlip)]
    assert [f.axis for f in flips] == ["y"]
    assert not any(isinstance(t, RandomFlip) for t in scene_transform(config.data, train=False).transforms)
