"""The paper's VoteNet ablations: PreEON, FullEON (exact equivariance) and VoteNet + NOCS."""

import math
from dataclasses import replace

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from eon.data.classes import PROCEDURAL_MEAN_SIZES
from eon.data.collate import collate_scenes
from eon.data.synthetic.indoor import ProceduralIndoor
from eon.data.transforms import Compose, HeightFeature, ResamplePoints
from eon.models.votenet.config import VoteNetLossConfig
from eon.models.votenet.graph import build_backbone, build_votenet, build_votenet_loss
from eon.geometry.group import rotate_points_by_element, rotate_points_yaw
from eon.models.votenet.ablations.losses import NocsLoss, RegionOrientationLoss, nocs_targets
from eon.models.votenet.ablations.full_eon import tie_break_orientation
from eon.models.votenet.ablations.nocs import NocsHead, procrustes_yaw
from eon.models.votenet.ablations.pre_suspension import ObjectFramePropagation
from eon.nn.backbones import count_parameters
from eon.ops import knn
from eon.verify import scene_equivariance
from tests.detectors.tiny import TINY_KPCONV, tiny_config


@pytest.fixture(scope="module")
def batch():
    transform = Compose([ResamplePoints(2048, seed=0), HeightFeature()])
    dataset = ProceduralIndoor("val", 2, seed=3, transform=transform)
    return collate_scenes([dataset[0], dataset[1]], max_objects=16)


# radii wide enough that the seed-level KPConv sees neighbours at its shell kernel points (with the
# tiny radii the 256 seeds are so sparse that only the centre kernel point sees any, which would
# make the last layer rotation invariant even in the scene frame)
WIDE_KPCONV = replace(TINY_KPCONV, radii=(0.8, 1.0, 1.5))


def _config(**kwargs):
    config = tiny_config(**kwargs)
    return replace(config, kpconv=WIDE_KPCONV) if config.backbone == "kpconv" else config


def _detector(seed=0, **kwargs):
    torch.manual_seed(seed)
    return build_votenet(_config(**kwargs), PROCEDURAL_MEAN_SIZES)


def _train_once(model, config, batch):
    model.train()
    losses = build_votenet_loss(config, VoteNetLossConfig(), model)(model(batch.clone()))
    losses["loss", "total"].backward()
    return losses


@pytest.mark.parametrize("detector", ["pre_eon_votenet", "full_eon_votenet"])
@pytest.mark.parametrize("backbone", ["kpconv", "pointnet2"])
def test_ablations_are_exactly_equivariant(batch, detector, backbone):
    model = _detector(detector=detector, backbone=backbone)
    report = scene_equivariance(model, batch, 4)
    assert report.passed, report.format()
    # after a training forward (BatchNorm statistics moved) too
    _train_once(model, _config(detector=detector, backbone=backbone), batch)
    report = scene_equivariance(model, batch, 4)
    assert report.passed, report.format()


class SceneFrame(nn.Module):
    """The last layer with every seed's frame forced to element 0 (the scene frame)."""

    def __init__(self, layer):
        super().__init__()
        self.layer = layer

    def forward(self, query_xyz, known_xyz, known, skip, weights):
        frame = torch.zeros_like(weights)
        frame[..., 0] = 1.0
        return self.layer(query_xyz, known_xyz, known, skip, frame)


def test_pre_eon_kpconv_last_layer_needs_the_object_frame(batch):
    model = _detector(detector="pre_eon_votenet")
    model["suspension"].last_layer = SceneFrame(model["suspension"].last_layer)
    report = scene_equivariance(model, batch, 4)
    assert not report.passed and report.center > 0.01, report.format()


def test_full_eon_is_equivariant_for_c2(batch):
    report = scene_equivariance(_detector(detector="full_eon_votenet", num_rotations=2), batch, 2)
    assert report.passed, report.format()


def test_graphs_have_the_named_stages(batch):
    assert list(_detector(detector="pre_eon_votenet").module.keys()) == [
        "seeds", "suspension", "voting", "aggregation", "proposal", "resumption", "postprocess"]
    assert list(_detector(detector="full_eon_votenet").module.keys()) == [
        "seeds", "voting", "aggregation", "suspension", "proposal", "resumption", "postprocess"]
    assert list(_detector(detector="votenet_nocs", num_rotations=1).module.keys()) == [
        "seeds", "suspension", "voting", "aggregation", "proposal", "resumption", "nocs", "postprocess"]
    full = _detector(detector="full_eon_votenet").eval()
    out = full(batch.clone())
    assert out["vote", "features_eqv"].shape == (2, 256, 16, 4)
    assert out["region", "features_eqv"].shape == (2, 16, 16, 4)
    assert out["region", "features"].shape == (2, 16, 16)


@pytest.mark.parametrize("detector,extra", [
    ("pre_eon_votenet", {"foreground", "orientation"}),
    ("full_eon_votenet", {"region_orientation"}),
    ("votenet_nocs", {"nocs"}),
])
def test_ablations_train(batch, detector, extra):
    n = 1 if detector == "votenet_nocs" else 4
    config = _config(detector=detector, num_rotations=n)
    model = _detector(detector=detector, num_rotations=n)
    losses = _train_once(model, config, batch)
    assert torch.isfinite(losses["loss", "total"])
    assert all(p.grad is not None for p in model.parameters() if p.requires_grad)
    assert extra <= set(losses["loss"].keys())


def test_pre_eon_runs_the_last_layer_plain_and_transfers_from_the_nearest_point(batch):
    model = _detector(detector="pre_eon_votenet").eval()
    seeds, suspension = model["seeds"], model["suspension"]
    assert len(seeds.backbone.fp_layers) == 1  # of the tiny backbone's two, the last one moved out
    plain_last = build_backbone(tiny_config(detector="votenet", num_rotations=1)).fp_layers[-1]
    assert count_parameters(suspension.last_layer) == count_parameters(plain_last)
    out = model(batch.clone())
    assert out["pre", "features_eqv"].shape == (2, 128, 16, 4)
    assert out["seed", "features"].shape == (2, 256, 16)
    nearest = torch.cdist(out["seed", "xyz"], out["pre", "xyz"]).argmin(dim=-1)
    assert torch.equal(knn(out["pre", "xyz"], out["seed", "xyz"], 1)[1][..., 0], nearest)
    logits = suspension.heads(out["pre", "features_eqv"])[1]
    assert torch.equal(out["seed", "orientation_logits"], torch.stack([logits[b, nearest[b]] for b in range(2)]))
    assert torch.equal(out["seed", "orientation_weights"].argmax(dim=-1), out["seed", "orientation"])


def test_object_frame_layer_is_the_plain_layer_on_the_rotated_neighbourhood():
    torch.manual_seed(1)
    plain = build_backbone(tiny_config(detector="votenet", num_rotations=1)).fp_layers[-1].eval()
    layer = ObjectFramePropagation(plain, 4).eval()
    query, known = torch.rand(1, 40, 3) * 2, torch.rand(1, 12, 3) * 2
    coarse, skip = torch.randn(1, 12, 16), torch.randn(1, 40, 8)
    for g in range(4):
        weights = torch.nn.functional.one_hot(torch.full((1, 40), g), 4).float()
        got = layer(query, known, coarse, skip, weights)
        rotated_q, rotated_k = (rotate_points_by_element(x, -g, 4) for x in (query, known))
        expected = plain(rotated_q, rotated_k, coarse.unsqueeze(-1), skip.unsqueeze(-1)).squeeze(-1)
        torch.testing.assert_close(got, expected, rtol=0, atol=1e-5)
    # and the layer is not rotation invariant without the frame (so the frame matters)
    frame0 = torch.nn.functional.one_hot(torch.zeros(1, 40, dtype=torch.long), 4).float()
    assert not torch.allclose(layer(query, known, coarse, skip, frame0), expected, atol=1e-3)


def test_region_tie_break_rolls_with_the_group():
    weights = torch.tensor([[[0.5, 0.0, 0.5, 0.0]]])
    direction = torch.tensor([[[-1.0, 0.1, 0.0]]])  # closest to element 2 (180 deg)
    assert int(tie_break_orientation(weights, direction)) == 2
    for m in range(4):
        rolled = torch.roll(weights, m, dims=-1)
        turned = rotate_points_by_element(direction, m, 4)
        assert int(tie_break_orientation(rolled, turned)) == (2 + m) % 4


def _region_loss_td(logits, yaw, symmetry, region_xyz):
    return TensorDict({
        "region": {"xyz": region_xyz, "orientation_logits": logits},
        "gt": {"boxes": torch.tensor([[[0.0, 0.0, 0.0, 1.0, 1.0, 1.0, yaw]]]), "symmetry": torch.tensor([[symmetry]]),
               "mask": torch.tensor([[True]])},
    }, batch_size=[1])


def test_region_orientation_loss_is_the_symmetry_aware_cross_entropy():
    logits = torch.tensor([[[0.2, 1.0, -0.5, 2.0], [3.0, 0.0, 0.0, 0.0]]])
    xyz = torch.tensor([[[0.1, 0.0, 0.0], [2.0, 0.0, 0.0]]])  # region 1 is far: not counted
    log_p = torch.log_softmax(logits[0, 0], dim=-1)
    loss = RegionOrientationLoss(4)
    plain = loss(_region_loss_td(logits, math.pi / 2, 0, xyz))["loss", "region_orientation"]
    torch.testing.assert_close(plain, -log_p[1])
    two_fold = loss(_region_loss_td(logits, math.pi / 2, 1, xyz))["loss", "region_orientation"]
    torch.testing.assert_close(two_fold, -log_p[3])  # bins 1 and 3 equivalent: the better one


def test_procrustes_recovers_a_known_yaw_exactly():
    torch.manual_seed(0)
    local = torch.rand(3, 20, 3) - 0.5
    yaw = torch.tensor([0.7, -2.9, 3.1])
    centre = torch.tensor([[1.0, -2.0, 0.5], [0.0, 3.0, 0.0], [-4.0, 0.0, 1.0]])
    scene = rotate_points_yaw(local, yaw[:, None]) + centre[:, None]
    offsets = scene - (centre[:, None] + 0.3)  # relative to an off-centre region point
    weight = torch.ones(3, 20)
    got, strength = procrustes_yaw(local, offsets, weight)
    torch.testing.assert_close(got, yaw, rtol=0, atol=1e-5)
    assert (strength > 0).all()
    # masked members (weight 0) do not matter, however wrong they are
    corrupted, weight[:, :5] = offsets.clone(), 0.0
    corrupted[:, :5] = 100.0
    torch.testing.assert_close(procrustes_yaw(local, corrupted, weight)[0], yaw, rtol=0, atol=1e-5)
    _, strength = procrustes_yaw(local[:, :1], offsets[:, :1], weight[:, :1] + 1)
    assert (strength == 0).all()  # one point: undetermined


class Constant(nn.Module):
    def __init__(self, value):
        super().__init__()
        self.value = value

    def forward(self, x):
        return self.value + 0.0 * x[..., :1]


def _nocs_scene(yaw=0.7):
    """One object (instance 0) with 10 seed points on it and 2 background seeds; one region at
    its centre whose members are all 12 seeds."""
    torch.manual_seed(0)
    box = torch.tensor([1.0, 2.0, 0.5, 1.2, 0.6, 0.8, yaw])
    local = (torch.rand(10, 3) - 0.5) * box[3:6]
    on_object = rotate_points_yaw(local, box[6]) + box[:3]
    seeds = torch.cat([on_object, torch.tensor([[3.0, 3.0, 0.0], [1.1, 2.0, 0.5]])])[None]
    instance = torch.tensor([[0] * 10 + [-1, -1]])
    return TensorDict({
        "points": seeds, "instance": instance,
        "seed": {"xyz": seeds, "index": torch.arange(12)[None]},
        "region": {"xyz": box[None, None, :3] + 0.05, "members": torch.arange(12)[None, None],
                   "member_count": torch.tensor([[12]]), "features": torch.randn(1, 1, 8)},
        "gt": {"boxes": box[None, None], "mask": torch.tensor([[True]]), "labels": torch.tensor([[0]]),
               "symmetry": torch.tensor([[0]])},
        "proposal": {"boxes": torch.cat([box[:6], torch.tensor([0.0])])[None, None]},
    }, batch_size=[1]), local, box


def test_nocs_targets_are_box_frame_coordinates_over_size_on_the_assigned_object():
    td, local, box = _nocs_scene()
    targets, mask = nocs_targets(td, 0.3)
    assert mask[0, 0].tolist() == [True] * 10 + [False, False]  # background seed inside the box: no target
    torch.testing.assert_close(targets[0, 0, :10], local / box[3:6], rtol=0, atol=1e-5)
    assert (targets[0, 0, :10].abs() <= 0.5 + 1e-6).all()


def test_perfect_nocs_gives_the_true_yaw_and_the_nocs_head_trains():
    td, local, box = _nocs_scene(yaw=-2.2)
    head = NocsHead(8, hidden=16)
    targets, _ = nocs_targets(td, 0.3)
    perfect = NocsHead(8, hidden=16)
    perfect.mlp = Constant(targets)
    td_valid = td.clone()
    td_valid["region", "member_count"] = torch.tensor([[10]])  # only the object's seeds
    out = perfect(td_valid)
    assert abs(float(out["proposal", "boxes"][0, 0, 6]) - (-2.2)) < 1e-5
    assert float(out["proposal", "box_yaw"][0, 0]) == 0.0
    # a few optimiser steps reduce the NOCS loss of a learned head
    loss = NocsLoss(0.3)
    optimiser = torch.optim.Adam(head.parameters(), lr=1e-2)
    values = []
    for _ in range(30):
        value = loss(head.train()(td.clone()))["loss", "nocs"]
        optimiser.zero_grad()
        value.backward()
        optimiser.step()
        values.append(float(value.detach()))
    assert values[-1] < 0.5 * values[0]


def test_undetermined_fit_keeps_the_heading():
    td, _, _ = _nocs_scene()
    td["region", "member_count"] = torch.tensor([[1]])
    out = NocsHead(8, hidden=16).eval()(td)
    assert float(out["proposal", "boxes"][0, 0, 6]) == 0.0


def test_new_detectors_reject_oracles_and_short_backbones():
    with pytest.raises(ValueError, match=r"oracles need a detector with suspension \(eon_votenet\)"):
        tiny_config(detector="pre_eon_votenet", oracle_orientation=True)
    config = tiny_config(detector="pre_eon_votenet")
    config = replace(config, kpconv=replace(TINY_KPCONV, num_seeds=64))
    with pytest.raises(ValueError, match="at least one FP layer"):
        build_votenet(config, PROCEDURAL_MEAN_SIZES)
