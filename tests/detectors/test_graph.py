"""The detector graph end to end: equivariance contract, composability, N=1 reduction, losses."""

import math

import pytest
import torch

from eon.data.classes import PROCEDURAL_MEAN_SIZES
from eon.data.collate import collate_scenes
from eon.data.synthetic.indoor import ProceduralIndoor
from eon.data.transforms import Compose, HeightFeature, ResamplePoints
from eon.geometry.group import rotate_points_yaw
from eon.models.votenet.config import VoteNetLossConfig
from eon.models.votenet.graph import build_votenet, build_votenet_loss
from eon.nn.backbones import KPConvBackbone
from eon.stages.seeds import SeedExtraction
from eon.verify import object_size_change, pick_probe_object, scene_equivariance
from tests.detectors.tiny import TINY_KPCONV, tiny_config


@pytest.fixture(scope="module")
def batch():
    torch.manual_seed(0)
    transform = Compose([ResamplePoints(2048, seed=0), HeightFeature()])
    dataset = ProceduralIndoor("val", 2, seed=3, transform=transform)
    return collate_scenes([dataset[0], dataset[1]], max_objects=16)


def _detector(seed=0, **kwargs):
    torch.manual_seed(seed)
    return build_votenet(tiny_config(**kwargs), PROCEDURAL_MEAN_SIZES).eval()


@pytest.mark.parametrize("backbone", ["kpconv", "pointnet2"])
def test_eon_votenet_is_equivariant_and_votenet_is_not(batch, backbone):
    eon = scene_equivariance(_detector(backbone=backbone), batch, 4)
    assert eon.passed, eon.format()
    assert eon.worst < 1e-4
    plain = scene_equivariance(_detector(detector="votenet", backbone=backbone, num_rotations=1), batch, 4)
    assert not plain.passed
    assert plain.center > 0.05 and plain.yaw > 0.05, plain.format()


def test_equivariance_holds_in_train_mode_statistics_and_for_c2(batch):
    detector = _detector(num_rotations=2)
    report = scene_equivariance(detector, batch, 2)
    assert report.passed, report.format()


def test_ion_is_not_equivariant(batch):
    report = scene_equivariance(_detector(detector="ion_votenet"), batch, 4)
    assert report.seed_feature < 1e-5  # same equivariant seeds ...
    assert not report.passed  # ... but boxes cannot rotate without an orientation hypothesis


class OracleBoxes(torch.nn.Module):
    """A stub detector with one proposal per object, objectness 1: its ground-truth box (exact at
    object level), or with ``axis_aligned`` the axis-aligned bounding box of its points (whose
    size changes when the object turns in place, as for a detector blind to object orientation)."""

    def __init__(self, axis_aligned: bool):
        super().__init__()
        self.axis_aligned = axis_aligned

    def forward(self, scene):
        boxes = scene["gt", "boxes"].clone()
        if self.axis_aligned:
            for i in range(boxes.shape[1]):
                mine = scene["points"][0][scene["instance"][0] == i]
                if len(mine):
                    low, high = mine.min(0).values, mine.max(0).values
                    boxes[0, i] = torch.cat([(low + high) / 2, high - low, torch.zeros(1)])
        scene["proposal", "boxes"] = boxes
        scene["proposal", "objectness"] = scene["gt", "mask"].float()
        return scene


def test_object_level_size_change_is_reported(batch):
    probe = batch[:1]
    instance = pick_probe_object(probe)
    detector = _detector()
    # turning by 0 degrees changes nothing: the measurement matches the same proposal again
    assert object_size_change(detector, probe, instance, angles_deg=(0.0,)) == 0.0
    assert math.isfinite(object_size_change(detector, probe, instance, angles_deg=(30.0, 60.0)))

    # (the untrained tiny detector's sizes hardly depend on its input: 0.0 at 30 and 60 degrees
    # here, ~1e-5 for other seeds; so the measurement itself is checked on stubs of known answer)
    angles = (30.0, 60.0)
    assert object_size_change(OracleBoxes(axis_aligned=False), probe, instance, angles_deg=angles) == 0.0
    # by hand: the object's points turned about its box centre, the change of their extent
    box = probe["gt", "boxes"][0, instance]
    points = probe["points"][0][probe["instance"][0] == instance]
    extent = points.max(0).values - points.min(0).values
    by_hand = []
    for degrees in angles:
        turned = rotate_points_yaw(points - box[:3], torch.tensor(math.radians(degrees))) + box[:3]
        turned_extent = turned.max(0).values - turned.min(0).values
        by_hand.append(float(((turned_extent - extent).abs() / extent).mean()))
    assert min(by_hand) > 0.01 and by_hand[0] != by_hand[1], by_hand  # a probe the measurement can tell from 0
    change = object_size_change(OracleBoxes(axis_aligned=True), probe, instance, angles_deg=angles)
    assert change == pytest.approx(sum(by_hand) / len(by_hand), rel=1e-5), (change, by_hand)


def test_select_subsequence_runs_seed_only_and_up_to_aggregation(batch):
    detector = _detector()
    seeds_only = detector.select_subsequence(out_keys=[("seed", "features")])
    assert list(seeds_only.module.keys()) == ["seeds", "suspension"]
    out = seeds_only(batch.clone())
    assert out["seed", "features"].shape == (2, 256, 16)
    assert ("vote", "xyz") not in out.keys(True)
    upto = detector.select_subsequence(out_keys=[("region", "features")])
    assert list(upto.module.keys()) == ["seeds", "suspension", "voting", "aggregation"]
    out = upto(batch.clone())
    assert out["region", "features"].shape == (2, 16, 16)


def test_swapping_the_backbone_stage_keeps_the_rest(batch):
    detector = _detector()
    other = TINY_KPCONV
    new_backbone = KPConvBackbone(1, num_rotations=4, npoints=other.npoints, radii=other.radii, nsamples=other.nsamples,
                                  channels=(4, 4, 8), fp_channels=16, num_seeds=other.num_seeds)
    head_before = {k: v.clone() for k, v in detector["proposal"].state_dict().items()}
    detector.module["seeds"] = SeedExtraction(new_backbone)
    out = detector(batch.clone())
    assert detector["seeds"].backbone is new_backbone
    assert all(torch.equal(v, detector["proposal"].state_dict()[k]) for k, v in head_before.items())
    assert out["detection", "boxes"].shape[-1] == 7
    assert scene_equivariance(detector, batch, 4).passed


def test_n1_eon_computes_exactly_votenet(batch):
    eon = _detector(num_rotations=1)
    plain = _detector(detector="votenet", num_rotations=1)
    # copy every shared parameter (the plain graph has no foreground/orientation heads)
    plain_state = plain.state_dict()
    shared = {k: v for k, v in eon.state_dict().items() if k in plain_state}
    assert set(plain_state) <= set(shared)
    plain.load_state_dict(shared)
    a, b = eon(batch.clone()), plain(batch.clone())
    for key in [("vote", "xyz"), ("region", "features"), ("proposal", "boxes"), ("proposal", "class_probs")]:
        assert torch.equal(a[key], b[key]), key


@pytest.mark.parametrize("detector", ["votenet", "eon_votenet", "ion_votenet"])
def test_losses_train_every_detector(batch, detector):
    n = 1 if detector == "votenet" else 4
    model = _detector(detector=detector, num_rotations=n).train()
    loss = build_votenet_loss(tiny_config(detector=detector, num_rotations=n), VoteNetLossConfig(), model)
    losses = loss(model(batch.clone()))
    assert losses.batch_size == torch.Size([])
    total = losses["loss", "total"]
    assert torch.isfinite(total)
    total.backward()
    grads = [p.grad for p in model.parameters() if p.requires_grad]
    assert all(g is not None for g in grads)
    names = set(losses["loss"].keys())
    assert {"vote", "objectness", "center", "heading_class", "size_residual", "semantic"} <= names
    assert ({"foreground", "orientation"} <= names) == (detector == "eon_votenet")


def test_oracles_use_ground_truth(batch):
    detector = _detector(oracle_orientation=True, oracle_segmentation=True)
    out = detector(batch.clone())
    from eon.stages.suspension import seed_labels

    labels = seed_labels(out, 4)
    fg = labels["foreground"]
    assert torch.equal(out["seed", "foreground_prob"], fg.float())
    assert torch.equal(out["seed", "orientation"][fg], labels["orientation_bin"][fg])


def test_bad_configs_are_clear():
    with pytest.raises(ValueError, match="plain backbone"):
        tiny_config(detector="votenet", num_rotations=4)
    with pytest.raises(ValueError, match="oracles need"):
        tiny_config(detector="votenet", num_rotations=1, oracle_orientation=True)
    with pytest.raises(ValueError, match="mean_sizes"):
        build_votenet(tiny_config(), torch.ones(3, 3))


def test_a_config_builds_the_same_initial_weights_every_time():
    from eon.experiment import load_experiment
    from eon.pipeline import load_detector
    from tests.detectors.tiny import TINY_OVERRIDES

    config = load_experiment("procedural_eon_votenet", TINY_OVERRIDES)
    a, b = load_detector(config, None).state_dict(), load_detector(config, None).state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    other = load_detector(load_experiment("procedural_eon_votenet", [*TINY_OVERRIDES, "train.seed=1"]), None).state_dict()
    assert not all(torch.equal(a[k], other[k]) for k in a)
