"""PointRCNN stage-two training targets: RoI sampling (OpenPCDet's proposal target layer) and the
corner loss; both street configs still train."""

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from eon.config import ConfigError
from eon.models.pointrcnn.config import PointRCNNConfig, PointRCNNLossConfig, RoISamplingConfig
from eon.geometry.box_coder import BoxCoder
from eon.geometry.group import wrap_angle
from eon.geometry.iou import box_iou_3d
from eon.models.pointrcnn.loss import PointRCNNLoss, corner_loss
from eon.models.pointrcnn.points import BinCoder
from eon.models.pointrcnn.refine import decode_residuals, encode_residuals
from eon.models.pointrcnn.roi import ROI_KEYS, RoISampling, RoISelection

GT = torch.tensor([[0.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.3], [20.0, 0.0, 0.0, 0.8, 0.6, 1.7, 0.0]])


def shifted(iou: float, gt: torch.Tensor = GT[0]) -> torch.Tensor:
    """A copy of ``gt`` moved along its own x axis so that its 3D IoU with ``gt`` is ``iou``."""
    dx = gt[3] * (1 - iou) / (1 + iou)  # same size, overlap (dx_gt - d) / (dx_gt + d)
    box = gt.clone()
    box[0] += dx * math.cos(gt[6])
    box[1] += dx * math.sin(gt[6])
    return box


def scene(ious, valid=None, labels=None):
    """A batch of one scene: RoIs with the given IoUs w.r.t. GT[0] (class 0), gt padded to 4 rows."""
    rois = torch.stack([shifted(i) if i > 0 else GT[0] + torch.tensor([50.0, 0, 0, 0, 0, 0, 0]) for i in ious])
    r = len(ious)
    valid = torch.ones(r, dtype=torch.bool) if valid is None else torch.tensor(valid)
    labels = torch.zeros(r, dtype=torch.long) if labels is None else torch.tensor(labels)
    gt = torch.zeros(4, 7)
    gt[:2] = GT
    roi = {"boxes": rois, "scores": torch.linspace(1, 0.5, r), "class_probs": torch.rand(r, 3), "labels": labels,
           "orientation": torch.zeros(r, dtype=torch.long), "index": torch.arange(r) + 100, "mask": valid}
    td = TensorDict({
        "roi": roi,
        "gt": {"boxes": gt, "labels": torch.tensor([0, 1, 0, 0]), "mask": torch.tensor([True, True, False, False])},
    }, batch_size=[])
    return td.unsqueeze(0)


FG, HARD, EASY = [0.9, 0.8, 0.7, 0.6, 0.58, 0.56], [0.5, 0.4, 0.3, 0.2, 0.15], [0.05, 0.0, 0.0]


def test_hand_built_ious_are_what_the_sampler_sees():
    td = scene(FG + HARD + EASY)
    iou = box_iou_3d(td["roi", "boxes"][0], GT[:1]).squeeze(-1)
    assert torch.allclose(iou, torch.tensor(FG + HARD + EASY), atol=1e-4)


@pytest.mark.parametrize("num_rois,ious,num_fg", [
    (8, FG + HARD + EASY, 4),  # enough foreground: fg_ratio * R
    (8, FG[:2] + HARD + EASY, 2),  # too few: all of it, the rest background
    (16, FG + HARD + EASY, 6),  # more slots than RoIs: background drawn with replacement
])
def test_sampler_takes_min_of_fg_ratio_and_foreground(num_rois, ious, num_fg):
    torch.manual_seed(0)
    sampler = RoISampling(num_rois=num_rois)
    out = sampler(scene(ious))
    iou, rows = out["roi", "target_iou"][0], out["roi", "index"][0] - 100
    assert out["roi", "boxes"].shape == (1, num_rois, 7) and out["roi", "mask"].all()
    assert (iou >= 0.55).sum() == num_fg and (iou[:num_fg] >= 0.55).all() and (iou[num_fg:] < 0.55).all()
    assert len(set(rows[:num_fg].tolist())) == num_fg  # foreground without replacement
    # every entry is the sampled row of the input, and the IoU is the box's own
    expected = box_iou_3d(out["roi", "boxes"][0], GT[:1]).squeeze(-1)
    assert torch.allclose(iou, expected, atol=1e-5)
    assert torch.equal(out["roi", "boxes"][0], scene(ious)["roi", "boxes"][0][rows])
    assert (out["roi", "gt_index"][0][:num_fg] == 0).all()
    num_bg = num_rois - num_fg
    hard = ((iou >= 0.1) & (iou < 0.55)).sum()
    assert hard == min(int(num_bg * 0.8), len(HARD)) and (iou < 0.1).sum() == num_bg - hard


def test_no_foreground_gives_all_background_and_no_background_all_foreground():
    torch.manual_seed(1)
    out = RoISampling(num_rois=8)(scene(HARD + EASY))
    assert (out["roi", "target_iou"] < 0.55).all() and out["roi", "mask"].all()
    assert (out["roi", "target_iou"] >= 0.1).sum() == 5  # int(0.8 * 8) = 6 hard asked, 5 there: all of them
    out = RoISampling(num_rois=8)(scene(HARD[:1] + [0.05]))  # small pools: easy ones with replacement
    assert (out["roi", "target_iou"] >= 0.1).sum() == 1 and (out["roi", "index"] == 101).sum() == 7
    out = RoISampling(num_rois=8)(scene(HARD[:2]))  # no easy background: all hard
    assert ((out["roi", "target_iou"] >= 0.1) & (out["roi", "target_iou"] < 0.55)).all()
    out = RoISampling(num_rois=8)(scene(FG[:3]))
    assert (out["roi", "target_iou"] >= 0.55).all()
    assert set((out["roi", "index"][0] - 100).tolist()) == {0, 1, 2}  # all of the pool, then repeats


def test_only_valid_rois_are_sampled_and_an_empty_scene_keeps_the_padding():
    torch.manual_seed(2)
    ious = FG + HARD + EASY
    valid = [i % 2 == 0 for i in range(len(ious))]
    out = RoISampling(num_rois=12)(scene(ious, valid))
    rows = out["roi", "index"][0] - 100
    assert all(valid[r] for r in rows.tolist()) and out["roi", "mask"].all()
    out = RoISampling(num_rois=5)(scene(ious, [False] * len(ious)))
    assert not out["roi", "mask"].any() and (out["roi", "index"] == 100).all()
    assert (out["roi", "target_iou"] == 0).all()


def test_iou_by_class_and_padded_gt():
    # a RoI of class 2 on a class-0 object is background by class, foreground without it
    torch.manual_seed(3)
    td = scene([0.9, 0.2, 0.05], labels=[2, 0, 0])
    by_class = RoISampling(num_rois=4)(td.clone())
    assert (by_class["roi", "target_iou"] < 0.55).all()
    agnostic = RoISampling(num_rois=4, by_class=False)(td.clone())
    assert agnostic["roi", "target_iou"][0, 0] > 0.89 and agnostic["roi", "gt_index"][0, 0] == 0
    # the second gt (class 1) is found by a class-1 RoI; the zero padded rows never are
    td = scene([0.9], labels=[1])
    td["roi", "boxes"][0, 0] = shifted(0.7, GT[1])
    out = RoISampling(num_rois=2)(td)
    assert torch.allclose(out["roi", "target_iou"], torch.tensor([[0.7, 0.7]]), atol=1e-4)
    assert (out["roi", "gt_index"] == 1).all()


def test_sampling_repeats_under_the_same_seed_and_eval_mode_is_the_identity():
    sampler = RoISampling(num_rois=8)
    draws = []
    for _ in range(2):
        torch.manual_seed(4)
        draws.append(sampler(scene(FG + HARD + EASY))["roi", "index"])
    assert torch.equal(*draws)
    sampler.eval()
    td = scene(FG + HARD + EASY)
    before = td.clone()
    out = sampler(td)
    keys = set(before.keys(include_nested=True, leaves_only=True))
    assert set(out.keys(include_nested=True, leaves_only=True)) == keys
    assert all(torch.equal(out["roi", k], before["roi", k]) for k in ROI_KEYS)


def test_selection_keeps_more_rois_in_training():
    selection = RoISelection(num_candidates=10, num_rois=2, nms_iou=0.5, num_train_rois=5)
    boxes = torch.tensor([[0.0, 0, 0, 4, 2, 1.5, 0], [10.0, 0, 0, 4, 2, 1.5, 0], [20.0, 0, 0, 4, 2, 1.5, 0]])
    args = boxes, torch.tensor([0.9, 0.8, 0.7]), torch.ones(3, dtype=torch.bool)
    index, mask = selection.select(*args)
    assert index.tolist() == [0, 1, 2, 0, 0] and mask.tolist() == [True, True, True, False, False]
    selection.eval()
    index, mask = selection.select(*args)
    assert index.tolist() == [0, 1] and mask.all()


def test_sampling_config_errors():
    with pytest.raises(ValueError, match="fg_ratio"):
        RoISamplingConfig(fg_ratio=1.5)
    with pytest.raises(ValueError, match="easy_bg_iou <= fg_iou"):
        RoISamplingConfig(easy_bg_iou=0.6)
    with pytest.raises(ValueError, match="num_train_rois=0"):
        PointRCNNConfig(num_train_rois=0)
    with pytest.raises(ValueError, match="corner_weight=-1"):
        PointRCNNLossConfig(corner_weight=-1.0)
    from eon.experiment import load_experiment

    with pytest.raises(ConfigError, match="model.roi_sampling.*roi_per_scene"):
        load_experiment("street_pointrcnn", ["model.roi_sampling.roi_per_scene=0"])


# ---------------------------------------------------------------- corner loss


def random_boxes(n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.cat([torch.randn(n, 3, generator=g) * 5, torch.rand(n, 3, generator=g) * 3 + 0.3,
                      (torch.rand(n, 1, generator=g) * 2 - 1) * math.pi], dim=1).double()


def reference_corner_loss(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """A direct loop: corners from the box definition, the gt turned by pi built by its yaw."""
    def corners(box):
        cx, cy, cz, dx, dy, dz, yaw = box
        c, s = math.cos(yaw), math.sin(yaw)
        out = []
        for sz in (-1, 1):
            for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
                x, y, z = sx * dx / 2, sy * dy / 2, sz * dz / 2
                out.append((cx + c * x - s * y, cy + s * x + c * y, cz + z))
        return np.array(out)

    losses = []
    for p, g in zip(pred, gt):
        turned = g.copy()
        turned[6] += math.pi
        cp, cg, ct = corners(p), corners(g), corners(turned)
        total = 0.0
        for i in range(8):
            d = min(np.linalg.norm(cp[i] - cg[i]), np.linalg.norm(cp[i] - ct[i]))
            total += 0.5 * d * d if d < 1 else d - 0.5
        losses.append(total / 8)
    return np.array(losses)


def test_corner_loss_is_zero_for_the_gt_and_the_gt_turned_by_pi():
    gt = random_boxes(50, 0)
    pred = gt.clone().requires_grad_()
    zero = corner_loss(pred, gt)
    assert zero.abs().max() == 0
    zero.sum().backward()
    assert torch.isfinite(pred.grad).all()
    turned = gt.clone()
    turned[:, 6] = wrap_angle(turned[:, 6] + math.pi)
    assert corner_loss(turned, gt).abs().max() < 1e-12
    moved = gt.clone()
    moved[:, 0] += 0.1
    assert (corner_loss(moved, gt) > 0).all()
    assert (corner_loss(gt + torch.tensor([0, 0, 0, 0, 0, 0, 0.5], dtype=gt.dtype), gt) > 0).all()


def test_corner_loss_agrees_with_a_direct_loop():
    gt, pred = random_boxes(40, 1), random_boxes(40, 2)
    pred[:20] = gt[:20] + 0.2 * random_boxes(20, 3)  # near ones (Huber's quadratic part) and far ones
    pred[:, 3:6] = pred[:, 3:6].abs() + 0.1
    expected = reference_corner_loss(pred.numpy(), gt.numpy())
    np.testing.assert_allclose(corner_loss(pred, gt).numpy(), expected, rtol=1e-9, atol=1e-12)


def rcnn_batch(residuals: torch.Tensor, rois: torch.Tensor, gt: torch.Tensor):
    """A minimal [1]-scene TensorDict for `PointRCNNLoss._rcnn_losses` (batch size [])."""
    r = rois.shape[0]
    td = TensorDict({
        "roi": {"boxes": rois[None], "mask": torch.ones(1, r, dtype=torch.bool)},
        "gt": {"boxes": gt[None], "mask": torch.ones(1, gt.shape[0], dtype=torch.bool)},
        "proposal": {"confidence_logits": torch.zeros(1, r), "box_residuals": residuals[None]},
    }, batch_size=[])
    return td


def _loss():
    mean_sizes = torch.tensor([[3.9, 1.6, 1.56], [0.8, 0.6, 1.73], [1.76, 0.6, 1.73]])
    return PointRCNNLoss(BinCoder(3.0, 0.5), BoxCoder(12, mean_sizes), 4)


def test_rcnn_corner_loss_in_the_loss_module_and_its_gradient():
    loss = _loss()
    gt = GT[:1]
    rois = torch.stack([shifted(0.8), shifted(0.7), shifted(0.6)])
    perfect = encode_residuals(gt.expand(3, 7), rois)
    turned = perfect.clone()
    turned[:, 6] += math.pi
    for residuals in (perfect, turned):
        residuals = residuals.clone().requires_grad_()
        out = loss._rcnn_losses(rcnn_batch(residuals, rois, gt))
        assert out["rcnn_corner"] < 1e-10
        out["rcnn_corner"].backward()
        assert torch.isfinite(residuals.grad).all()
    assert loss._rcnn_losses(rcnn_batch(perfect, rois, gt))["rcnn_box"] < 1e-10
    wrong = (perfect + 0.3).requires_grad_()
    out = loss._rcnn_losses(rcnn_batch(wrong, rois, gt))
    assert out["rcnn_corner"] > 0.01
    out["rcnn_corner"].backward()
    assert wrong.grad.abs().sum() > 0
    decoded = decode_residuals(wrong.detach(), rois)
    assert torch.allclose(out["rcnn_corner"], corner_loss(decoded, gt.expand(3, 7)).mean(), atol=1e-6)


def test_rcnn_losses_use_the_samplers_assignment_when_present():
    loss = _loss()
    gt = torch.stack([GT[0], shifted(0.3)])  # a second gt next to the first
    rois = torch.stack([shifted(0.8), shifted(0.7)])
    residuals = encode_residuals(GT[:1].expand(2, 7), rois)
    td = rcnn_batch(residuals, rois, gt)
    assert loss._rcnn_losses(td)["rcnn_corner"] < 1e-10  # computes IoU itself: both RoIs on gt 0
    td["roi", "target_iou"] = torch.tensor([[0.9, 0.9]])
    td["roi", "gt_index"] = torch.tensor([[1, 1]])
    assert loss._rcnn_losses(td)["rcnn_corner"] > 0.01  # follows the given (other) gt
    td["roi", "target_iou"] = torch.tensor([[0.3, 0.3]])  # no foreground: no box or corner loss
    out = loss._rcnn_losses(td)
    assert out["rcnn_corner"] == 0 and out["rcnn_box"] == 0


def test_confidence_targets_binary_ignores_the_band_and_iou_is_soft():
    import torch.nn.functional as F

    gt = GT[:1]
    rois = torch.stack([shifted(0.8), shifted(0.7), shifted(0.6)])
    td = rcnn_batch(torch.zeros(3, 7), rois, gt)
    td["roi", "gt_index"] = torch.zeros(1, 3, dtype=torch.long)
    td["roi", "target_iou"] = torch.tensor([[0.9, 0.5, 0.2]])  # foreground, in the ignored band, background
    logits = torch.tensor([[2.0, -1.0, 0.5]])
    td["proposal", "confidence_logits"] = logits
    binary = _loss()._rcnn_losses(td)["rcnn_confidence"]
    expected = F.binary_cross_entropy_with_logits(logits[0, [0, 2]], torch.tensor([1.0, 0.0]))
    assert torch.allclose(binary, expected, atol=1e-5)  # the 0.5 RoI is not scored
    soft = PointRCNNLoss(BinCoder(3.0, 0.5), BoxCoder(12, torch.ones(3, 3)), 4, confidence_target="iou")
    target = torch.tensor([1.0, (0.5 - 0.45) / 0.15, 0.0])
    assert torch.allclose(soft._rcnn_losses(td)["rcnn_confidence"],
                          F.binary_cross_entropy_with_logits(logits[0], target), atol=1e-5)
    with pytest.raises(ValueError, match="confidence_target"):
        PointRCNNLoss(BinCoder(3.0, 0.5), BoxCoder(12, torch.ones(3, 3)), 4, confidence_target="soft")


# ---------------------------------------------------------------- the shipped street configs


@pytest.mark.parametrize("name", ["street_pointrcnn", "street_eon_pointrcnn"])
def test_street_config_training_step(name):
    from eon.experiment import build_dataset, build_model, load_experiment
    from eon.pipeline import make_collate

    config = load_experiment(name, ["data.street.num_train_scenes=2"])
    torch.manual_seed(0)
    model, loss = build_model(config)
    data = build_dataset(config.data, "train", train=True)
    batch = make_collate(config.data.max_objects)([data[0], data[1]])
    model.train()
    td = model(batch)
    scalars = td.copy()
    scalars.batch_size = []
    out = loss(scalars)
    assert torch.isfinite(out["loss", "total"]) and torch.isfinite(out["loss", "rcnn_corner"])
    out["loss", "total"].backward()
    per_scene = config.model.roi_sampling.roi_per_scene
    assert td["roi", "boxes"].shape == (2, per_scene, 7) and td["roi", "target_iou"].shape == (2, per_scene)
    assert td["roi", "points"].shape[:2] == (2, per_scene)
