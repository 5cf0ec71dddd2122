"""PointRCNN / EON-PointRCNN: training step, equivariance contract, box codings, RoI pooling."""

import math

import pytest
import torch

from eon.data.collate import collate_scenes
from eon.data.labels import gather_per_point
from eon.data.readers.scannet import instance_from_boxes
from eon.data.schema import make_scene
from eon.models.backbones import PointNet2BackboneConfig
from eon.models.pointrcnn.config import PointRCNNConfig, PointRCNNLossConfig, RefinementConfig, RoISamplingConfig
from eon.models.pointrcnn.graph import build_pointrcnn, build_pointrcnn_loss
from eon.geometry.boxes import points_in_boxes
from eon.geometry.group import rotate_boxes_by_element, rotate_points_by_element, wrap_angle
from eon.models.pointrcnn.points import BinCoder
from eon.models.pointrcnn.refine import decode_residuals, encode_residuals
from eon.models.pointrcnn.roi import RoISelection, from_roi_frame, points_in_rois
from eon.stages.suspension import seed_labels
from eon.verify import scene_equivariance
from eon.config import ConfigError
from eon.experiment import load_experiment

MEAN_SIZES = torch.tensor([[3.9, 1.6, 1.56], [0.8, 0.6, 1.73], [1.76, 0.6, 1.73]])
TINY = dict(
    pointnet2=PointNet2BackboneConfig(
        npoints=(256, 128, 64, 32), radii=(1.0, 2.0, 4.0, 8.0), nsamples=(16, 12, 8, 8),
        sa_channels=((8, 16), (16, 16), (16, 32), (32, 32)), fp_channels=((32,), (16,), (16,)),
    ),
    seed_head_channels=(16,), point_head_channels=(16,), num_candidates=64, num_rois=8, num_train_rois=16,
    roi_sampling=RoISamplingConfig(roi_per_scene=8), pool_points=32,
    refinement=RefinementConfig(npoints=(16,), radii=(0.5,), nsamples=(8,), sa_channels=((16, 16),),
                                global_channels=(32,), xyz_channels=16, head_channels=(16,)),
)


def street_scene(seed: int, num_points: int = 2048, num_objects: int = 4):
    """A small street-like scene: a ground plane and box-filled cars / pedestrians / cyclists."""
    g = torch.Generator().manual_seed(seed)
    boxes, labels = [], []
    for _ in range(num_objects):
        label = int(torch.randint(0, 3, (1,), generator=g))
        size = MEAN_SIZES[label] * (0.9 + 0.2 * torch.rand(3, generator=g))
        xy = (torch.rand(2, generator=g) - 0.5) * 30
        yaw = (torch.rand(1, generator=g) * 2 - 1) * math.pi
        boxes.append(torch.cat([xy, size[2:] / 2 - 1.7, size, yaw]))
        labels.append(label)
    boxes = torch.stack(boxes)
    ground = torch.cat([(torch.rand(num_points // 2, 2, generator=g) - 0.5) * 40,
                        torch.full((num_points // 2, 1), -1.7)], dim=1)
    parts = [ground]
    per_object = (num_points - num_points // 2) // num_objects + 1
    for box in boxes:
        local = (torch.rand(per_object, 3, generator=g) - 0.5) * box[3:6]
        c, s = math.cos(box[6]), math.sin(box[6])
        parts.append(torch.stack([c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1], local[:, 2]], 1)
                     + box[:3])
    points = torch.cat(parts)[:num_points]
    features = torch.rand(num_points, 1, generator=g)
    return make_scene(points, features, instance_from_boxes(points, boxes), boxes, torch.tensor(labels), None,
                      scene_index=seed, num_classes=3)


@pytest.fixture(scope="module")
def batch():
    return collate_scenes([street_scene(0), street_scene(1)], max_objects=8)


def _build(detector="eon_pointrcnn", num_rotations=4, seed=0):
    torch.manual_seed(seed)
    config = PointRCNNConfig(detector=detector, num_rotations=num_rotations, **TINY)
    model = build_pointrcnn(config, MEAN_SIZES)
    return config, model, build_pointrcnn_loss(config, PointRCNNLossConfig(), model)


@pytest.mark.parametrize("detector,num_rotations", [("eon_pointrcnn", 4), ("pointrcnn", 1)])
def test_training_step_gives_finite_losses_and_gradients_everywhere(batch, detector, num_rotations):
    _, model, loss = _build(detector, num_rotations)
    model.train()
    td = model(batch.clone())
    scalars = td.clone(recurse=False)
    scalars.batch_size = []
    out = loss(scalars)
    names = ["segmentation", "orientation", "point_class", "point_location", "point_heading", "point_size",
             "rcnn_confidence", "rcnn_box", "rcnn_corner", "total"]
    assert all(torch.isfinite(out["loss", n]) for n in names)
    assert out["loss", "segmentation"] > 0 and out["loss", "point_location"] > 0 and out["loss", "rcnn_confidence"] > 0
    out["loss", "total"].backward()
    for stage in ("seeds", "suspension", "point_head", "refinement"):
        grads = [p.grad for p in model[stage].parameters()]
        assert all(g is not None and torch.isfinite(g).all() for g in grads), stage
        assert any(g.abs().sum() > 0 for g in grads), stage
    assert td["detection", "boxes"].shape[-1] == 7
    assert td["roi", "boxes"].shape == (2, 8, 7) and td["roi", "mask"].dtype == torch.bool  # roi_per_scene
    assert td["roi", "target_iou"].shape == (2, 8) and td["roi", "gt_index"].dtype == torch.long


def test_eon_pointrcnn_is_equivariant_and_pointrcnn_is_not(batch):
    _, eon, _ = _build()
    report = scene_equivariance(eon, batch, 4)
    assert report.passed, report.format()
    _, plain, _ = _build("pointrcnn", 1)
    report = scene_equivariance(plain, batch, 4)
    assert not report.passed
    assert report.center > 0.05 and report.yaw > 0.05, report.format()


def test_stage_one_boxes_and_rois_rotate_with_the_scene(batch):
    _, model, _ = _build()
    model.eval()
    with torch.no_grad():
        base = model(batch.clone())
        rotated = batch.clone()
        rotated["points"] = rotate_points_by_element(batch["points"], 1, 4)
        rotated["gt", "boxes"] = rotate_boxes_by_element(batch["gt", "boxes"], 1, 4)
        out = model(rotated)
    # seeds whose orientation logits tie exactly (e.g. a dead ReLU layer) have no frame: no yaw
    framed = base["point", "has_frame"]
    assert torch.equal(out["point", "has_frame"], framed) and framed.float().mean() > 0.9
    expected = rotate_boxes_by_element(base["point", "boxes"], 1, 4)[framed]
    boxes = out["point", "boxes"][framed]
    assert torch.allclose(boxes[:, :6], expected[:, :6], atol=1e-4)
    assert wrap_angle(boxes[:, 6] - expected[:, 6]).abs().max() < 1e-4
    assert torch.allclose(out["point", "boxes"][..., :3], rotate_points_by_element(base["point", "boxes"][..., :3], 1, 4),
                          atol=1e-4)  # centres rotate for every seed (tied offsets are averaged)
    assert torch.equal(out["roi", "index"], base["roi", "index"])
    assert torch.equal(out["roi", "orientation"], (base["roi", "orientation"] + 1) % 4)
    assert torch.allclose(out["roi", "points"], base["roi", "points"], atol=1e-4)  # canonical frame: invariant


def test_bin_coding_round_trip_and_clamping():
    coder = BinCoder(3.0, 0.5)
    assert coder.num_bins == 12
    offset = torch.linspace(-3.0, 2.999, 1001)
    bins, residual = coder.encode(offset)
    assert bins.min() == 0 and bins.max() == 11 and residual.abs().max() <= 0.5
    assert torch.allclose(coder.decode(bins, residual), offset, atol=1e-5)
    far_bins, _ = coder.encode(torch.tensor([-10.0, 10.0]))
    assert far_bins.tolist() == [0, 11]
    with pytest.raises(ValueError, match="multiple of bin_size"):
        BinCoder(3.0, 0.7)


def test_stage_one_decoding_inverts_the_loss_targets(batch):
    """Head outputs set to the loss's own targets decode to the gt boxes, in any seed frame g~."""
    config, model, loss = _build()
    td = model.select_subsequence(out_keys=[("point", "class_logits")])(batch.clone())
    g = torch.randint(0, 4, td["seed", "orientation"].shape, generator=torch.Generator().manual_seed(0))
    td["seed", "orientation"] = g
    td["seed", "orientation_weights"] = torch.nn.functional.one_hot(g, 4).float()
    labels = seed_labels(td, 4)
    inverse = loss.rotations[g].transpose(-1, -2)
    offset = (inverse * labels["vote_target"].unsqueeze(-2)).sum(-1)
    yaw = wrap_angle(labels["yaw"] - g * (math.pi / 2))
    coder, box_coder = loss.loc_coder, loss.box_coder
    big = 50.0
    with torch.no_grad():
        for axis, name in ((0, "x"), (1, "y")):
            bins, residual = coder.encode(offset[..., axis])
            td["point", f"{name}_bin_logits"] = torch.nn.functional.one_hot(bins, coder.num_bins) * big
            td["point", f"{name}_residuals"] = residual.unsqueeze(-1).expand(-1, -1, coder.num_bins).clone()
        td["point", "z_offset"] = offset[..., 2]
        heading_bin, heading_res = box_coder.encode_heading(yaw)
        td["point", "heading_logits"] = torch.nn.functional.one_hot(heading_bin, 12) * big
        td["point", "heading_residuals"] = heading_res.unsqueeze(-1).expand(-1, -1, 12).clone()
        label = labels["label"].clamp_min(0)
        instance = torch.gather(td["instance"], 1, td["seed", "index"])
        size = gather_per_point(td["gt", "boxes"][..., 3:6], instance, 1.0)
        td["point", "class_logits"] = torch.nn.functional.one_hot(label, 3) * big
        td["point", "size_residuals"] = box_coder.encode_size(size, label).unsqueeze(-2).expand(-1, -1, 3, 3).clone()
        model["point_resumption"](td)
    fg = labels["foreground"] & (labels["vote_target"][..., :2].abs() < 2.9).all(-1)
    assert fg.sum() >= 5
    expected = torch.gather(td["gt", "boxes"], 1, instance.clamp_min(0).unsqueeze(-1).expand(-1, -1, 7))
    boxes = td["point", "boxes"]
    assert torch.allclose(boxes[fg][:, :6], expected[fg][:, :6], atol=1e-4)
    assert wrap_angle(boxes[fg][:, 6] - expected[fg][:, 6]).abs().max() < 1e-4
    # the loss is small at its own targets (only the bounded cross-entropies remain)
    losses = loss._point_box_losses(td, labels)
    assert losses["point_size"] < 1e-6 and losses["point_heading"] < 1e-6


def test_refinement_residuals_round_trip():
    g = torch.Generator().manual_seed(1)
    rois = torch.cat([torch.randn(20, 3, generator=g) * 10, torch.rand(20, 3, generator=g) * 3 + 0.5,
                      (torch.rand(20, 1, generator=g) * 2 - 1) * math.pi], dim=1)
    boxes = rois.clone()
    boxes[:, :3] += torch.randn(20, 3, generator=g)
    boxes[:, 3:6] *= torch.rand(20, 3, generator=g) + 0.5
    boxes[:, 6] = wrap_angle(boxes[:, 6] + torch.randn(20, generator=g))
    decoded = decode_residuals(encode_residuals(boxes, rois), rois)
    assert torch.allclose(decoded[:, :6], boxes[:, :6], atol=1e-5)
    assert wrap_angle(decoded[:, 6] - boxes[:, 6]).abs().max() < 1e-5
    assert torch.allclose(encode_residuals(rois, rois), torch.zeros(20, 7), atol=1e-6)


def test_roi_pooling_takes_first_points_inside_and_canonicalisation_inverts():
    g = torch.Generator().manual_seed(2)
    points = (torch.rand(2, 500, 3, generator=g) - 0.5) * torch.tensor([20.0, 20.0, 4.0])
    rois = torch.cat([(torch.rand(2, 5, 3, generator=g) - 0.5) * 10, torch.rand(2, 5, 3, generator=g) * 3 + 1,
                      (torch.rand(2, 5, 1, generator=g) * 2 - 1) * math.pi], dim=-1)
    rois[1, 4, :3] = 1000.0  # empty
    margin, m = 0.5, 16
    index, count, local = points_in_rois(points, rois, margin, m)
    enlarged = rois.clone()
    enlarged[..., 3:6] += 2 * margin
    inside = points_in_boxes(points, enlarged, eps=0.0).transpose(1, 2)  # reference [B,R,P]
    for b in range(2):
        for r in range(5):
            hits = torch.nonzero(inside[b, r]).squeeze(-1)
            assert count[b, r] == min(len(hits), m)
            n = int(count[b, r])
            assert torch.equal(index[b, r, :n], hits[:n])
            if n:
                assert (index[b, r, n:] == hits[0]).all()
    assert count[1, 4] == 0 and (index[1, 4] == 0).all()
    back = from_roi_frame(local, rois)
    gathered = torch.stack([points[b][index[b]] for b in range(2)])
    assert torch.allclose(back, gathered, atol=1e-4)


def test_roi_selection_pads_with_the_best_roi_and_skips_tied_seeds():
    selection = RoISelection(num_candidates=10, num_rois=4, nms_iou=0.5)
    boxes = torch.tensor([[0.0, 0, 0, 4, 2, 1.5, 0], [0.1, 0, 0, 4, 2, 1.5, 0], [10.0, 0, 0, 4, 2, 1.5, 0]])
    scores = torch.tensor([0.9, 0.8, 0.95])
    index, mask = selection.select(boxes, scores, torch.tensor([True, True, True]))
    assert index.tolist() == [2, 0, 2, 2] and mask.tolist() == [True, True, False, False]
    index, mask = selection.select(boxes, scores, torch.tensor([True, True, False]))
    assert index.tolist() == [0, 0, 0, 0] and mask.tolist() == [True, False, False, False]


def test_config_and_build_errors():
    with pytest.raises(ValueError, match="num_rotations: 1"):
        PointRCNNConfig(detector="pointrcnn", num_rotations=4)
    with pytest.raises(ValueError, match="pool_points"):
        PointRCNNConfig(pool_points=64)
    with pytest.raises(ValueError, match=r"mean_sizes must be \[3,3\]"):
        build_pointrcnn(PointRCNNConfig(**TINY), torch.ones(10, 3))


def test_eon_pointrcnn_is_equivariant_on_procedural_streets():
    from eon.data.synthetic.street import ProceduralStreet
    from eon.data.transforms import ResamplePoints

    streets = ProceduralStreet("val", 2, seed=5, transform=ResamplePoints(2048, seed=0))
    street_batch = collate_scenes([streets[0], streets[1]], max_objects=32)
    _, model, _ = _build()
    report = scene_equivariance(model, street_batch, 4)
    assert report.passed, report.format()


@pytest.mark.parametrize("name", ["kitti_pointrcnn", "kitti_eon_pointrcnn", "street_pointrcnn", "street_eon_pointrcnn"])
def test_shipped_configs_build(name):
    from pathlib import Path

    from eon.config import from_dict, load_yaml

    path = Path(__file__).resolve().parents[2] / "configs" / f"{name}.yaml"
    data = load_yaml(path)
    config = from_dict(PointRCNNConfig, data["model"], str(path), "model.")
    loss_config = from_dict(PointRCNNLossConfig, data.get("loss") or {}, str(path), "loss.")
    assert config.equivariant == name.split("_")[1].startswith("eon")
    model = build_pointrcnn(config, MEAN_SIZES)
    build_pointrcnn_loss(config, loss_config, model)


def test_class_balanced_segmentation_gives_each_class_the_same_total_weight():
    from eon.models.pointrcnn.loss import class_balance_weights

    label = torch.tensor([[0, 0, 0, 1, -1], [0, 2, -1, -1, -1]])
    weights = class_balance_weights(label, label >= 0)
    fg = label >= 0
    assert torch.equal(weights[~fg], torch.ones(4))
    for c in (0, 1, 2):  # 6 foreground seeds, 3 classes: 2 each
        assert float(weights[label == c].sum()) == pytest.approx(2.0)
    assert float(weights[fg].sum()) == pytest.approx(6.0)
    config = load_experiment("street_pointrcnn", ["loss.segmentation_balance=class"])
    assert config.loss.segmentation_balance == "class"
    with pytest.raises(ConfigError, match="segmentation_balance"):
        load_experiment("street_pointrcnn", ["loss.segmentation_balance=classes"])
