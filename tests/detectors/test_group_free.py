"""Group-Free-3D and EON-Liu et al.: stages (KPS targets, per-stage loss averaging, relative
positional terms), equivariance of the whole detector under C_4 and C_2 (eval and train mode),
the N = 1 reduction, a training smoke run and the config round trip."""

import math

import pytest
import torch

from eon.data.classes import PROCEDURAL_MEAN_SIZES
from eon.data.collate import collate_scenes
from eon.data.synthetic.indoor import ProceduralIndoor
from eon.data.transforms import Compose, HeightFeature, ResamplePoints
from eon.models.group_free.config import GroupFreeConfig, GroupFreeLossConfig
from eon.models.group_free.graph import build_group_free, build_group_free_loss
from eon.geometry.group import group_matrices, rotate_boxes_by_element, rotate_points_by_element
from eon.models.group_free.loss import kps_positives
from eon.nn.transformer import AbsolutePositions, RelativePositions
from eon.train.schedules import set_lr
from eon.train.trainer import TrainConfig, build_optimizer
from eon.verify import rotate_batch, scene_equivariance
from tests.detectors.tiny import TINY_OVERRIDES, TINY_POINTNET2

NUM_LAYERS = 2


@pytest.fixture(scope="module")
def batch():
    transform = Compose([ResamplePoints(2048, seed=0), HeightFeature()])
    dataset = ProceduralIndoor("val", 2, seed=3, transform=transform)
    return collate_scenes([dataset[0], dataset[1]], max_objects=16)


def tiny(detector="eon_group_free", num_rotations=4, **kwargs) -> GroupFreeConfig:
    settings = dict(pointnet2=TINY_POINTNET2, num_queries=16, num_layers=NUM_LAYERS, num_heads=2, ffn_channels=32,
                    seed_head_channels=(16,), position_hidden=8)
    return GroupFreeConfig(detector=detector, num_rotations=num_rotations, **{**settings, **kwargs})


def build(seed=0, **kwargs):
    torch.manual_seed(seed)
    return build_group_free(tiny(**kwargs), PROCEDURAL_MEAN_SIZES).eval()


# ------------------------------------------------------------------------------- stages


def test_kps_positives_are_the_four_seeds_nearest_each_centre_in_box_units():
    # object 0: a long box turned by 90 degrees (length along y); object 1 with only two seeds
    boxes = torch.tensor([[[0.0, 0.0, 0.0, 4.0, 1.0, 1.0, math.pi / 2], [5.0, 5.0, 0.0, 1.0, 1.0, 1.0, 0.0]]])
    seeds = torch.tensor([[
        [0.0, 0.9, 0.0],   # 0.9 along the length (4 m): 0.225 box units -> positive
        [0.0, 1.2, 0.0],   # 0.3 -> positive
        [0.0, -1.5, 0.0],  # 0.375 -> positive
        [0.45, 0.0, 0.0],  # 0.45 across the width (1 m): 0.45 units -> positive (4th)
        [0.6, 0.0, 0.0],   # 0.6 units: 5th nearest, negative (in metres it is the 2nd nearest)
        [0.0, 0.1, 0.0],   # background seed right at the centre: never positive
        [5.2, 5.0, 0.0], [5.0, 4.7, 0.0],  # object 1: both of its seeds
    ]])
    instance = torch.tensor([[0, 0, 0, 0, 0, -1, 1, 1]])
    positive = kps_positives(seeds, instance, boxes, num_positives=4)
    assert positive.tolist() == [[True, True, True, True, False, False, True, True]]
    assert kps_positives(seeds, torch.full_like(instance, -1), boxes[:, :0]).sum() == 0


def test_the_loss_is_kps_plus_the_mean_over_every_stage(batch):
    model = build().train()
    loss = build_group_free_loss(tiny(), GroupFreeLossConfig(), model)
    out = model(batch.clone())
    losses = loss(out)["loss"]
    stages = torch.stack([losses[f"stage{s}"] for s in range(NUM_LAYERS + 1)])
    assert torch.allclose(losses["detection"], 0.8 * losses["kps"] + stages.mean())
    seed_terms = 0.1 * (losses["foreground"] + losses["orientation"])
    assert torch.allclose(losses["total"], 10 * (losses["detection"] + seed_terms))
    # each stage's loss reads its own predictions only
    out["stage1", "class_logits"] = out["stage1", "class_logits"] + torch.randn_like(out["stage1", "class_logits"])
    changed = loss(out)["loss"]
    differs = [not torch.equal(changed[f"stage{s}"], losses[f"stage{s}"]) for s in range(NUM_LAYERS + 1)]
    assert differs == [False, True, False]


def _rotate_inputs(m, n, centers, sizes, orientation, seeds):
    rotated = (rotate_points_by_element(centers, m, n), sizes, (orientation + m) % n,
               rotate_points_by_element(seeds, m, n))
    return rotated


@pytest.mark.parametrize("n", [4, 6])
def test_relative_position_terms_rotate_with_the_query(n):
    torch.manual_seed(0)
    terms = RelativePositions(num_heads=3, hidden=8)
    rotations = group_matrices(n)
    centers, sizes, seeds = torch.randn(2, 5, 3), torch.rand(2, 5, 3), torch.randn(2, 7, 3)
    orientation = torch.randint(0, n, (2, 5))

    def biases(c, s, o, x):
        return terms(c, s, rotations[o], o.float() * (2 * math.pi / n), x)

    base = biases(centers, sizes, orientation, seeds)
    assert base[0].shape == (2, 3, 5, 5) and base[1].shape == (2, 3, 5, 7)
    for m in range(1, n):
        turned = biases(*_rotate_inputs(m, n, centers, sizes, orientation, seeds))
        for a, b in zip(base, turned):
            assert torch.allclose(a, b, atol=1e-5)
    shift = torch.tensor([3.0, -2.0, 0.5])
    moved = biases(centers + shift, sizes, orientation, seeds + shift)
    assert all(torch.allclose(a, b, atol=1e-5) for a, b in zip(base, moved))
    # the terms depend on the frame: the same geometry seen from other query frames differs
    other = biases(centers, sizes, (orientation + 1) % n, seeds)
    assert not torch.allclose(base[1], other[1], atol=1e-3)
    # the authors' absolute embeddings do not rotate (the reason EON replaces them)
    absolute = AbsolutePositions(6).eval()
    rotated = _rotate_inputs(1, n, centers, sizes, orientation, seeds)
    assert not torch.allclose(absolute(centers, sizes, seeds)[1], absolute(rotated[0], sizes, rotated[3])[1], atol=1e-3)


# ------------------------------------------------------------------------------- detector


@pytest.mark.parametrize("n", [4, 2])
def test_eon_group_free_is_equivariant_and_group_free_is_not(batch, n):
    report = scene_equivariance(build(num_rotations=n), batch, n)
    assert report.passed, report.format()
    if n == 4:
        plain = scene_equivariance(build(detector="group_free", num_rotations=1), batch, 4)
        assert not plain.passed and plain.center > 0.05 and plain.yaw > 0.05, plain.format()


def test_equivariance_holds_in_train_mode_every_stage(batch):
    """Batch statistics and dropout (same draws: the queries come in the same order) included."""
    model = build().train()
    torch.manual_seed(1)
    base = model(batch.clone())
    for k in range(1, 4):
        torch.manual_seed(1)
        out = model(rotate_batch(batch, k, 4))
        assert torch.equal(out["query", "index"], base["query", "index"])
        for stage in range(NUM_LAYERS + 1):
            expected = rotate_boxes_by_element(base[f"stage{stage}", "boxes"], k, 4)
            boxes = out[f"stage{stage}", "boxes"]
            assert torch.allclose(boxes[..., :6], expected[..., :6], atol=1e-4), (k, stage)
            yaw = torch.remainder(boxes[..., 6] - expected[..., 6] + math.pi, 2 * math.pi) - math.pi
            assert yaw.abs().max() < 1e-4
            assert torch.allclose(out[f"stage{stage}", "class_probs"], base[f"stage{stage}", "class_probs"], atol=1e-5)


def test_n1_eon_group_free_computes_exactly_group_free_plus_a_foreground_head(batch):
    eon = build(num_rotations=1)
    plain = build(detector="group_free", num_rotations=1, position="relative")
    plain_state = plain.state_dict()
    extra = {k for k in eon.state_dict() if k not in plain_state}
    assert extra and all(k.startswith("module.suspension.heads.") for k in extra)
    plain.load_state_dict({k: v for k, v in eon.state_dict().items() if k in plain_state})
    a, b = eon(batch.clone()), plain(batch.clone())
    assert ("seed", "foreground_logits") in a.keys(True)
    keys = [("query", "index"), ("proposal", "boxes"), ("proposal", "class_probs"), ("detection", "boxes")]
    keys += [(f"stage{s}", "center") for s in range(NUM_LAYERS + 1)]
    for key in keys:
        assert torch.equal(a[key], b[key]), key


def test_training_lowers_the_loss_with_the_decoder_at_its_smaller_learning_rate(batch):
    model = build().train()
    loss = build_group_free_loss(tiny(), GroupFreeLossConfig(), model)
    optimizer = build_optimizer(model, TrainConfig(optimizer="adamw", lr=2e-3, decoder_lr_scale=0.1, weight_decay=5e-4))
    set_lr(optimizer, 2e-3)
    assert isinstance(optimizer, torch.optim.AdamW)
    assert [g["lr"] for g in optimizer.param_groups] == pytest.approx([2e-3, 2e-4])
    decoder = {id(p) for p in model["decoder"].transformer.parameters()}
    assert {id(p) for p in optimizer.param_groups[1]["params"]} == decoder
    totals = []
    for _ in range(12):
        total = loss(model(batch.clone()))["loss", "total"]
        optimizer.zero_grad()
        total.backward()
        optimizer.step()
        totals.append(total.item())
    assert sum(totals[-3:]) / 3 < 0.8 * sum(totals[:3]) / 3, totals


def test_decoder_lr_scale_needs_a_decoder():
    with pytest.raises(ValueError, match="decoder_lr_scale"):
        build_optimizer(torch.nn.Linear(2, 2), TrainConfig(decoder_lr_scale=0.1))


# ------------------------------------------------------------------------------- configs


@pytest.mark.parametrize("name", ["procedural_group_free", "procedural_eon_group_free", "scan2cad_group_free",
                                  "scan2cad_eon_group_free"])
def test_config_round_trip(name):
    from eon.config import to_dict
    from eon.experiment import experiment_from_dict, load_experiment

    config = load_experiment(name)
    again = experiment_from_dict(to_dict(config))
    assert again == config and type(again.model) is GroupFreeConfig
    assert config.model.position == ("relative" if config.model.equivariant else "absolute")
    assert config.train.optimizer == "adamw" and config.train.decoder_lr_scale == 0.1


def test_the_procedural_config_trains_and_resumes(tmp_path):
    from eon.experiment import load_experiment
    from eon.pipeline import train as train_experiment

    overrides = [o for o in TINY_OVERRIDES if ".kpconv." not in o and "aggregation" not in o and "num_proposals" not in o]
    overrides += ["model.num_queries=16", "model.num_layers=1", "model.num_heads=2", "model.ffn_channels=32",
                  "train.batch_size=2", "train.epochs=1"]
    config = load_experiment("procedural_eon_group_free", overrides)
    assert config.model.pointnet2.fp_channels[-1][-1] == 16
    train_experiment(config, tmp_path / "run", max_steps=1)
    assert (tmp_path / "run" / "checkpoints" / "last.pt").is_file()
    # resuming restores the optimizer with its two parameter groups
    assert train_experiment(config, tmp_path / "run", resume="auto", max_steps=2)["step"] == 2


def test_bad_group_free_configs_are_clear():
    with pytest.raises(ValueError, match="position: relative"):
        tiny(position="absolute")
    with pytest.raises(ValueError, match="plain backbone"):
        tiny(detector="group_free", num_rotations=4)
    with pytest.raises(ValueError, match="divisible by num_heads"):
        tiny(num_heads=5)
    with pytest.raises(ValueError, match="num_layers=0"):
        tiny(num_layers=0)
