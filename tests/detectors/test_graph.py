"""The detector graph end to end: equivariance contract, composability, N=1 reduction, losses."""

import math

import pytest
import torch

from eon.data.classes import PROCEDURAL_MEAN_SIZES
from eon.data.collate import collate_scenes
from eon.data.synthetic.indoor import ProceduralIndoor
from eon.data.transforms import Compose, HeightFeature, ResamplePoints
from eon.models.votenet.config import VoteNetLossConfig
from eon.models.votenet.graph import build_votenet, build_votenet_loss
from eon.nn.backbones import KPConvBackbone
from eon.stages.seeds import SeedExtraction
from eon.geometry.iou import box_iou_3d
from eon.verify import scene_equivariance, turn_objects, turned_objects, verify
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
    """A stub detector with one detection per object: its ground-truth box (exact at object
    level), or with ``axis_aligned`` the axis-aligned bounding box of its points (whose size and
    overlap change when the object turns in place, as for a detector blind to object orientation)."""

    def __init__(self, axis_aligned: bool):
        super().__init__()
        self.axis_aligned = axis_aligned

    def forward(self, scene):
        boxes = scene["gt", "boxes"].clone()
        if self.axis_aligned:
            for b in range(boxes.shape[0]):
                for i in range(boxes.shape[1]):
                    mine = scene["points"][b][scene["instance"][b] == i]
                    if len(mine):
                        low, high = mine.min(0).values, mine.max(0).values
                        boxes[b, i] = torch.cat([(low + high) / 2, high - low, torch.zeros(1)])
        scene["detection", "boxes"] = boxes
        scene["detection", "mask"] = scene["gt", "mask"].clone()
        return scene


def test_objects_turned_in_place_are_measured_against_the_turned_truth(batch):
    angles = (0.0, 30.0, 90.0)
    exact = turned_objects(OracleBoxes(axis_aligned=False), batch, angles)
    assert exact.num_objects == int(batch["gt", "mask"].sum())
    assert exact.rate == [1.0] * 3 and all(m == pytest.approx(1.0) for m, _ in exact.iou)
    assert all(m == pytest.approx(0.0, abs=1e-5) for series in (exact.centre, exact.size) for m, _ in series)
    assert all(m == pytest.approx(0.0, abs=1e-3) for m, _ in exact.yaw)

    # axis-aligned boxes of the points: by hand for one object at 30 degrees
    blind = turned_objects(OracleBoxes(axis_aligned=True), batch, angles)
    scene = turn_objects(batch[0], math.radians(30.0))
    k = int(torch.nonzero(scene["gt", "mask"])[0])
    points = scene["points"][scene["instance"] == k]
    low, high = points.min(0).values, points.max(0).values
    aabb = torch.cat([(low + high) / 2, high - low, torch.zeros(1)])
    assert box_iou_3d(scene["gt", "boxes"][k][None], aabb[None])[0, 0] < 0.9  # a turn the measurement can see
    assert blind.iou[1][0] < blind.iou[0][0] and blind.iou[1][0] < blind.iou[2][0] + 1e-6
    # a box that is the turned truth's length and width swapped and turned by 90 degrees is no error
    swapped = scene["gt", "boxes"][k].clone()
    swapped[[3, 4]] = swapped[[4, 3]]
    swapped[6] += math.pi / 2
    assert box_iou_3d(swapped[None], scene["gt", "boxes"][k][None])[0, 0] == pytest.approx(1.0, abs=1e-4)


def test_verify_reports_the_turned_objects_of_a_real_detector(batch):
    report = verify(_detector(), batch, 4, angles_deg=(0.0, 45.0))
    assert report.passed and report.turned.angles_deg == (0.0, 45.0)
    assert "objects turned in place" in report.format() and " 45 " in report.format()
    assert report.turned.summary().startswith("objects turned in place: matched IoU")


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
