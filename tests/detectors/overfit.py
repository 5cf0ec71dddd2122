"""The learning-health overfit protocol, shared by tests/detectors/test_learning_health.py and
bench/learning_health_spread.py (which measures the spread its thresholds are set from).

A shipped procedural config's model and optimiser overfit a few fixed rooms: no augmentation,
constant learning rate and batch-norm momentum, one batch (all rooms) per step.
"""

from __future__ import annotations

import os

import torch

from eon.data.collate import collate_scenes
from eon.experiment import build_dataset, build_model, load_experiment
from eon.stages.suspension import seed_labels
from eon.pipeline import evaluate, make_collate
from eon.train.trainer import SeededScenes, Trainer, seed_everything

OVERFIT_ROOMS = 2
OVERFIT_POINTS = 2048


def learning_health_seed() -> int:
    """The seed of the learning-health trainings: $EON_LEARNING_HEALTH_SEED (default 0), so the
    suite's verdict can be checked at other seeds (issue 24's done-when)."""
    value = os.environ.get("EON_LEARNING_HEALTH_SEED", "0")
    try:
        return int(value)
    except ValueError:
        raise ValueError(f"EON_LEARNING_HEALTH_SEED must be an integer, got {value!r}") from None


def learning_health_sabotage() -> str | None:
    """$EON_LEARNING_HEALTH_SABOTAGE: a `SABOTAGES` name to break the learning-health trainings on
    purpose (they must then fail), or unset."""
    name = os.environ.get("EON_LEARNING_HEALTH_SABOTAGE") or None
    if name is not None and name not in SABOTAGES:
        raise ValueError(f"EON_LEARNING_HEALTH_SABOTAGE={name!r} is not one of {', '.join(SABOTAGES)}")
    return name


def _freeze_vote_head(detector) -> None:
    generator = detector["voting"].generator
    for param in generator.parameters():
        param.requires_grad_(False)
    forward = generator.forward
    generator.forward = lambda features: forward(features.detach())


def _unrotate_resumption(detector) -> None:
    resumption = detector["resumption"]
    resumption.rotations.copy_(torch.eye(3).expand_as(resumption.rotations))


# Builds broken on purpose, each (config overrides, function that breaks the built detector): the
# learning-health thresholds must fail every one of them.
SABOTAGES = {
    # the proposal count shipped before the fix: FPS centres over mostly-background votes
    "proposals64": (("model.num_proposals=64",), None),
    # the vote loss trains nothing: the votes stay what the untrained head makes of the features
    "frozen_vote_head": ((), _freeze_vote_head),
    # region-frame offsets resumed without their frame's rotation (C_1: a no-op, every frame is the identity)
    "unrotated_resumption": ((), _unrotate_resumption),
}


def overfit_config(name: str, steps: int, seed: int = 0, sabotage: str | None = None):
    """``name``'s config set up to overfit ``OVERFIT_ROOMS`` rooms for ``steps`` steps at ``seed``
    (with the config overrides of the `SABOTAGES` entry ``sabotage``)."""
    extra = SABOTAGES[sabotage][0] if sabotage else ()
    return load_experiment(name, [
        f"data.procedural.num_train_scenes={OVERFIT_ROOMS}", "data.procedural.num_val_scenes=1",
        f"data.num_points={OVERFIT_POINTS}",
        "data.augment.flip=false", "data.augment.flip_y=false", "data.augment.rotate_degrees=0",
        f"train.batch_size={OVERFIT_ROOMS}", f"train.epochs={steps}", "train.lr_decay_epochs=[]",
        "train.bn_momentum_step=100000", "train.log_every=100000", "train.device=cpu", f"train.seed={seed}",
        *extra,
    ])


def perturb_weights(detector: torch.nn.Module, scale: float, seed: int) -> None:
    """Multiply every parameter by (1 + scale * N(0, 1)): what another CPU's float order does to a
    trajectory after its first step, made on purpose."""
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for param in detector.parameters():
            param.mul_(1 + scale * torch.randn(param.shape, generator=generator))


def vote_ratio(detector, rooms, config) -> float:
    """Median distance of foreground seeds' votes to their object centres over the median
    distance of the seeds themselves (an untrained vote head: about 1)."""
    batch = collate_scenes([rooms[i] for i in range(len(rooms))], config.data.max_objects)
    was_training = detector.training
    detector.eval()
    with torch.no_grad():
        out = detector(batch)
    detector.train(was_training)
    labels = seed_labels(out, config.model.num_rotations)
    foreground = labels["foreground"]
    target = out["seed", "xyz"] + labels["vote_target"]
    vote_error = (out["vote", "xyz"] - target).norm(dim=-1)[foreground]
    seed_error = labels["vote_target"].norm(dim=-1)[foreground]
    return float(vote_error.median()) / float(seed_error.median())


def train_overfit(config, run_dir, *, perturb: float = 0.0, eval_every: int = 0, on_eval=None,
                  sabotage: str | None = None):
    """Train ``config`` (from `overfit_config`) in ``run_dir``; returns (detector, the rooms).

    ``perturb``: see `perturb_weights`. ``eval_every`` > 0 calls ``on_eval(step, detector,
    rooms)`` every that many steps (the model in eval mode, training unaffected).
    ``sabotage``: a `SABOTAGES` name, whose function breaks the detector before training (the
    config must come from ``overfit_config(..., sabotage=sabotage)``).
    """
    seed_everything(config.train.seed)
    detector, loss = build_model(config)
    if perturb:
        perturb_weights(detector, perturb, config.train.seed + 1)
    if sabotage and SABOTAGES[sabotage][1] is not None:
        SABOTAGES[sabotage][1](detector)
    rooms = SeededScenes(build_dataset(config.data, "train", train=False), config.train.seed, 0)
    eval_fn = None
    if eval_every:
        def eval_fn(model, epoch):
            on_eval(epoch + 1, model, rooms)
            return {}
    trainer = Trainer(detector, loss, build_dataset(config.data, "train", train=True),
                      make_collate(config.data.max_objects), config.train, run_dir,
                      eval_fn=eval_fn, eval_every_epochs=eval_every)
    trainer.fit()
    detector.eval()
    return detector, rooms


def overfit_map(detector, rooms, config) -> float:
    """mAP@0.25 of ``detector`` on the rooms it was trained on."""
    return float(evaluate(detector, rooms, config)["mAP@0.25"])
