"""Learning health: the shipped procedural detectors can learn at all.

Checks that a detector which runs but does not detect fails:
- ground-truth boxes encoded by the box coder, resumed and post-processed by the detector's own
  stages score AP 1.0 (the decode/NMS/threshold/evaluation path loses nothing);
- with the shipped procedural config's model and optimiser, a detector overfits two fixed rooms
  (tests/detectors/overfit.py: 2048 points, no augmentation, constant LR) to a high mAP@0.25 on
  those rooms;
- after that training, the votes of foreground seeds have moved towards their object centres.

The verdict must not depend on the machine. Another CPU sums floats in another order, so the same
seeded run lands elsewhere on its curve, and mAP on 2 rooms jumps by +-0.15 from one checkpoint
to the next. So the trainings run to where the curve is no longer steep, the mAP is the mean of
the last three checkpoints (25 steps apart) and each threshold sits below the worst of the
measured healthy runs with a margin, and above every build broken on purpose.

Measured by ``bench/learning_health_spread.py`` (runs/learning_health; the float order changed by
the seed 0/1/2, 1 or 2 torch threads, and a 1e-7 relative perturbation of the initial weights):

6 healthy runs per config (seed 0/1/2 at 1 thread; seed 0 at 2 threads; seeds 0/1 with
perturbed weights) and the builds broken on purpose (`SABOTAGES`, seeds 0 and 1), all at this
module's protocol (2026-12-19, AMD EPYC, 2 cores). mAP = mean of the last 3 checkpoints:

| config, step | healthy mAP min / median / max | healthy vote ratio max | broken: best mAP | broken: lowest vote ratio |
|---|---|---|---|---|
| VoteNet, 300 | 0.485 / 0.577 / 0.595 | 0.614 | proposals64 0.095, frozen_vote_head 0.162 | frozen_vote_head 1.45 |
| EON-VoteNet, 300 | 0.242 / 0.468 / 0.578 | 0.692 | proposals64 0.177, frozen_vote_head 0.221 | frozen_vote_head 1.35 |
| EON-VoteNet, 400 | 0.445 / 0.624 / 0.692 | 0.619 | proposals64 0.108 (0.165 at 375) | frozen_vote_head 1.26 |

So VoteNet trains 300 steps and EON-VoteNet 400 (at 300 its slowest run, seed 0 at 2 threads,
is barely above a broken build). Thresholds: mAP > 0.32 (VoteNet) and > 0.28 (EON-VoteNet), about
midway: 0.16-0.17 from the worst healthy run and from the best broken one; vote ratio < 0.85
for both (healthy <= 0.62, a vote head that does not learn >= 1.26). A frozen vote head still
reaches mAP 0.32 on EON-VoteNet (proposals from the seeds' own features). The 64-proposal build fails
the mAP test, the frozen vote head the vote test; a resumption that ignores its region frame's
rotation still overfits 2 axis-aligned rooms (mAP 0.53 at 400) and fails the ground-truth test
below, which decodes in the frames of every group element.

Run the suite at another seed with ``EON_LEARNING_HEALTH_SEED=N`` (and other thread counts with
``EON_TEST_THREADS``, tests/conftest.py); ``EON_LEARNING_HEALTH_SABOTAGE=NAME`` trains a build
broken on purpose (`tests.detectors.overfit.SABOTAGES`), which must fail.
"""

from __future__ import annotations

import math
import statistics

import pytest
import torch

from eon.data.collate import collate_scenes
from eon.eval.indoor import IndoorEvaluator
from eon.experiment import build_dataset, build_model, class_names, load_experiment
from eon.geometry.group import TWO_PI, wrap_angle
from eon.train.trainer import SeededScenes
from tests.detectors.overfit import (
    SABOTAGES, learning_health_sabotage, learning_health_seed, overfit_config, overfit_map, train_overfit, vote_ratio,
)

# EON-VoteNet trains longer: its orientation head has to learn before its region frames mean
# anything, and how soon that happens depends on the float order (module docstring)
OVERFIT_STEPS = {"procedural_votenet": 300, "procedural_eon_votenet": 400}
CHECKPOINT_SPACING, CHECKPOINT_COUNT = 25, 3  # mAP is the mean of the last 3 checkpoints: one is too jumpy


def checkpoints(name: str) -> list[int]:
    steps = OVERFIT_STEPS[name]
    return [steps - CHECKPOINT_SPACING * i for i in reversed(range(CHECKPOINT_COUNT))]


# thresholds (see the module docstring for the distributions they are set from)
OVERFIT_MAP = {"procedural_votenet": 0.32, "procedural_eon_votenet": 0.28}
VOTE_RATIO = {"procedural_votenet": 0.85, "procedural_eon_votenet": 0.85}


@pytest.fixture(scope="module", params=["procedural_votenet", "procedural_eon_votenet"])
def overfit(request, tmp_path_factory):
    """(config, trained detector, the rooms it was trained on, {step: mAP@0.25} at its checkpoints)."""
    sabotage = learning_health_sabotage()
    config = overfit_config(request.param, OVERFIT_STEPS[request.param], learning_health_seed(), sabotage)
    maps = {}

    def on_eval(step, detector, rooms):
        if step in checkpoints(request.param):
            maps[step] = overfit_map(detector, rooms, config)

    detector, rooms = train_overfit(config, tmp_path_factory.mktemp(request.param), eval_every=CHECKPOINT_SPACING,
                                    on_eval=on_eval, sabotage=sabotage)
    return config, detector, rooms, maps


@pytest.mark.slow
def test_detector_overfits_a_few_rooms(overfit):
    config, detector, rooms, maps = overfit
    assert sorted(maps) == checkpoints(config.name)
    assert statistics.mean(maps.values()) > OVERFIT_MAP[config.name], (config.name, maps)


@pytest.mark.slow
def test_votes_of_foreground_seeds_move_to_their_centres(overfit):
    config, detector, rooms, _ = overfit
    ratio = vote_ratio(detector, rooms, config)  # an untrained vote head: about 1
    assert ratio < VOTE_RATIO[config.name], (config.name, ratio)
@pytest.mark.parametrize("name", ["procedural_votenet", "procedural_eon_votenet"])
def test_ground_truth_through_box_coder_and_postprocess_scores_ap_one(name):
    """Proposals that encode the gt exactly (in region frames turned by every group element for
    EON) are decoded by the detector's resumption and post-processing stages into AP 1.0."""
    config = load_experiment(name, ["data.procedural.num_val_scenes=3"])
    detector, _ = build_model(config)
    sabotage = learning_health_sabotage()
    if sabotage and SABOTAGES[sabotage][1] is not None:
        SABOTAGES[sabotage][1](detector)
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
