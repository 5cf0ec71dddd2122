"""Learning health: the shipped procedural detectors can learn at all.

Checks that a detector which runs but does not detect fails:
- ground-truth boxes encoded by the box coder, resumed and post-processed by the detector's own
  stages score AP 1.0 (the decode/NMS/threshold/evaluation path loses nothing);
- with the shipped procedural config's model and optimiser, a detector overfits two fixed rooms
  (2048 points, no augmentation, 150 steps for VoteNet, 250 for EON-VoteNet) to a high mAP@0.25
  on those rooms;
- after that training, the votes of foreground seeds have moved towards their object centres.

Thresholds, from measurements of exactly this setup (2 rooms, seed 0; VoteNet at 150 steps): VoteNet
reaches mAP@0.25 0.60 with the shipped 256 proposals and 0.075 with the 64 proposals shipped
before (its FPS centres over mostly-background votes miss most objects: 0.8% of proposals within
0.3 m of an object vs 3.1%), so 0.45 separates the two. Its median vote error falls to 0.65 of the
seeds' distance to their centres (0.86 with 64 proposals), EON-VoteNet's to 0.755 (at 150 steps). EON-VoteNet
starts later, because its orientation head has to learn before its region frames mean anything:
trained exactly as here (one thread, the suite's: tests/conftest.py) it reaches 0.207 / 0.291 /
0.451 at steps 150 / 200 / 250 (seed 0, channels-last batch norm; the same 0.207 inside a CI run
of the suite, so the run is reproducible). Step 150 is on the steep, jumpy part of the curve:
0.312 at step 151, and 0.346 at 150 before the batch-norm layout change. So EON-VoteNet trains
250 steps. Its threshold, 0.25, is well under the measured 0.451 and far above
a model that does not learn (< 0.05). (On the 240
training rooms it is ahead of VoteNet from step 240 on: docs/results.md.)
"""

from __future__ import annotations

import math

import pytest
import torch

from eon.data.collate import collate_scenes
from eon.eval.indoor import IndoorEvaluator
from eon.experiment import build_dataset, build_model, class_names, load_experiment
from eon.geometry.group import TWO_PI, wrap_angle
from eon.modules.suspension import seed_labels
from eon.pipeline import evaluate, make_collate
from eon.train.trainer import SeededScenes, Trainer, seed_everything

OVERFIT_ROOMS = 2
OVERFIT_POINTS = 2048
OVERFIT_STEPS = {"procedural_votenet": 150, "procedural_eon_votenet": 250}  # see the module docstring
OVERFIT_MAP = {"procedural_votenet": 0.45, "procedural_eon_votenet": 0.25}


def _overfit_config(name: str):
    return load_experiment(name, [
        f"data.procedural.num_train_scenes={OVERFIT_ROOMS}", "data.procedural.num_val_scenes=1",
        f"data.num_points={OVERFIT_POINTS}",
        "data.augment.flip=false", "data.augment.flip_y=false", "data.augment.rotate_degrees=0",
        f"train.batch_size={OVERFIT_ROOMS}", f"train.epochs={OVERFIT_STEPS[name]}", "train.lr_decay_epochs=[]",
        f"train.bn_momentum_step={OVERFIT_STEPS[name]}", "train.log_every=1000", "train.device=cpu",
    ])


@pytest.fixture(scope="module", params=["procedural_votenet", "procedural_eon_votenet"])
def overfit(request, tmp_path_factory):
    """(config, trained detector, the rooms it was trained on) for a shipped procedural config."""
    config = _overfit_config(request.param)
    seed_everything(config.train.seed)
    detector, loss = build_model(config)
    rooms = build_dataset(config.data, "train", train=True)
    trainer = Trainer(detector, loss, rooms, make_collate(config.data.max_objects), config.train,
                      tmp_path_factory.mktemp(request.param))
    trainer.fit()
    detector.eval()
    return config, detector, SeededScenes(build_dataset(config.data, "train", train=False), config.train.seed, 0)


def test_detector_overfits_a_few_rooms(overfit):
    config, detector, rooms = overfit
    result = evaluate(detector, rooms, config)
    assert result["mAP@0.25"] > OVERFIT_MAP[config.name], (config.name, result["mAP@0.25"], result.get("AP@0.25"))


def test_votes_of_foreground_seeds_move_to_their_centres(overfit):
    config, detector, rooms = overfit
    batch = collate_scenes([rooms[i] for i in range(len(rooms))], config.data.max_objects)
    with torch.no_grad():
        out = detector(batch)
    labels = seed_labels(out, config.model.num_rotations)
    foreground = labels["foreground"]
    target = out["seed", "xyz"] + labels["vote_target"]
    vote_error = (out["vote", "xyz"] - target).norm(dim=-1)[foreground]
    seed_error = labels["vote_target"].norm(dim=-1)[foreground]  # where an untrained vote starts
    # measured: 0.65 (VoteNet), 0.755 (EON-VoteNet) of the seeds' distance; untrained ~1.0
    limit = 0.85 if config.model.equivariant else 0.75
    assert float(vote_error.median()) < limit * float(seed_error.median()), (
        float(vote_error.median()), float(seed_error.median()))


@pytest.mark.parametrize("name", ["procedural_votenet", "procedural_eon_votenet"])
def test_ground_truth_through_box_coder_and_postprocess_scores_ap_one(name):
    """Proposals that encode the gt exactly (in region frames turned by every group element for
    EON) are decoded by the detector's resumption and post-processing stages into AP 1.0."""
    config = load_experiment(name, ["data.procedural.num_val_scenes=3"])
    detector, _ = build_model(config)
    detector.eval()
    coder = detector["resumption"].box_coder
    n = config.model.num_rotations
    scenes = SeededScenes(build_dataset(config.data, "val", train=False), 0, 0)
    batch = collate_scenes([scenes[i] for i in range(3)], config.data.max_objects)
    boxes, labels, mask = batch["gt", "boxes"], batch["gt", "labels"], batch["gt", "mask"]
    b, k = labels.shape
    c, bins = config.model.num_classes, config.model.num_heading_bins
    orientation = torch.arange(b * k).reshape(b, k) % n  # region frames of every element
    angle = orientation.float() * (TWO_PI / n)
    region_xyz = boxes[..., :3] + torch.tensor([0.05, -0.03, 0.02])  # a vote cluster off the centre
    offset_scene = boxes[..., :3] - region_xyz
    cos, sin = torch.cos(-angle), torch.sin(-angle)
    offset = torch.stack([cos * offset_scene[..., 0] - sin * offset_scene[..., 1],
                          sin * offset_scene[..., 0] + cos * offset_scene[..., 1], offset_scene[..., 2]], -1)
    heading_bin, heading_res = coder.encode_heading(wrap_angle(boxes[..., 6] - angle))
    size_res = coder.encode_size(boxes[..., 3:6], labels)
    sure = 20.0
    proposal = {
        "objectness_logits": torch.stack([torch.where(mask, -sure, sure), torch.where(mask, sure, -sure)], -1),
        "center_offset": offset,
        "heading_logits": torch.nn.functional.one_hot(heading_bin, bins).float() * sure,
        "heading_residuals": heading_res.unsqueeze(-1).expand(b, k, bins).clone(),
        "size_logits": torch.nn.functional.one_hot(labels, c).float() * sure,
        "size_residuals": size_res.unsqueeze(-2).expand(b, k, c, 3).clone(),
        "class_logits": torch.nn.functional.one_hot(labels, c).float() * sure,
    }
    td = batch.clone()
    td.set(("region", "xyz"), region_xyz)
    td.set(("region", "orientation"), orientation)
    for key, value in proposal.items():
        td.set(("proposal", key), value)
    out = detector["postprocess"](detector["resumption"](td))
    evaluator = IndoorEvaluator(class_names(config.data), (0.25, 0.5))
    evaluator.update_batch(out)
    result = evaluator.compute()
    assert result["mAP@0.25"] == pytest.approx(1.0) and result["mAP@0.5"] == pytest.approx(1.0), result
    assert math.isclose(float(out["detection", "scores"][out["detection", "mask"]].max()), 1.0, rel_tol=1e-6)


def test_a_training_step_runs_every_stage_the_loss_needs_and_skips_post_processing():
    from eon.train.trainer import ModelWithLoss
    from tests.detectors.tiny import TINY_OVERRIDES

    config = load_experiment("procedural_eon_votenet", TINY_OVERRIDES)
    detector, loss = build_model(config)
    scenes = build_dataset(config.data, "train", train=False)
    batch = collate_scenes([scenes[0], scenes[1]], config.data.max_objects)
    losses = ModelWithLoss(detector, loss)(batch)
    assert torch.isfinite(losses["total"]) and "orientation" in losses
    assert ("proposal", "boxes") in batch.keys(include_nested=True)
    assert "detection" not in batch.keys()  # no NMS in training
