"""Train, evaluate and predict with an experiment config: the glue between config, data, the
detector graph, the trainer, the evaluator and telemetry. The CLI (`eon.cli`) calls these."""

from __future__ import annotations

import json
import math
from functools import partial
from pathlib import Path

import torch
from torch.utils.data import DataLoader

from eon.data.collate import collate_scenes
from eon.eval.indoor import IndoorEvaluator
from eon.experiment import ExperimentConfig, build_dataset, build_model, class_names, config_dict
from eon.train.checkpoint import CheckpointError, load_checkpoint
from eon.train.trainer import SeededScenes, Trainer, resolve_device


def make_collate(max_objects: int):
    return partial(collate_scenes, max_objects=max_objects)


def eval_datasets(config: ExperimentConfig) -> dict:
    """{split: dataset} for the config's evaluation splits (no augmentation, seeded per scene)."""
    return {
        split: SeededScenes(build_dataset(config.data, split, train=False), config.train.seed, 0)
        for split in config.data.eval_splits
    }


@torch.no_grad()
def evaluate(detector, dataset, config: ExperimentConfig, device=None, max_scenes: int | None = None) -> dict:
    """AP/mAP/AR of ``detector`` on ``dataset`` (the evaluator's JSON-ready dict)."""
    device = device or next(detector.parameters()).device
    evaluator = IndoorEvaluator(class_names(config.data), config.eval.iou_thresholds)
    if max_scenes is not None:
        dataset = torch.utils.data.Subset(dataset, range(min(max_scenes, len(dataset))))
    loader = DataLoader(dataset, batch_size=config.eval.batch_size, shuffle=False,
                        collate_fn=make_collate(config.data.max_objects))
    was_training = detector.training
    detector.eval()
    for batch in loader:
        out = detector(batch.to(device))
        evaluator.update_batch(out.to("cpu"))
    detector.train(was_training)
    return evaluator.compute()


def evaluate_splits(detector, config: ExperimentConfig, device=None) -> dict:
    return {split: evaluate(detector, ds, config, device) for split, ds in eval_datasets(config).items()}


def train(config: ExperimentConfig, run_dir, resume=False, max_steps: int | None = None, telemetry=None) -> dict:
    """Train the experiment's detector in ``run_dir``; evaluates on the eval splits at the end
    (and every ``eval.every_epochs`` epochs). Returns the trainer's summary plus ``eval``."""
    detector, loss = build_model(config)
    train_set = build_dataset(config.data, "train", train=True)
    datasets = eval_datasets(config)

    def eval_fn(model, epoch):
        return {split: _summary(evaluate(model, ds, config)) for split, ds in datasets.items()}

    trainer = Trainer(
        detector, loss, train_set, make_collate(config.data.max_objects), config.train, run_dir,
        telemetry=telemetry, eval_fn=eval_fn, eval_every_epochs=config.eval.every_epochs or config.train.epochs,
        resolved_config=config_dict(config),
    )
    summary = trainer.fit(resume=resume, max_steps=max_steps)
    summary["run_dir"] = str(run_dir)
    return summary


def _summary(results: dict) -> dict:
    """The headline numbers of an evaluation (full per-class results stay in the JSON)."""
    return {k: v for k, v in results.items() if k.startswith(("mAP@", "AR@"))} | {
        k: v for k, v in results.items() if k.startswith("AP@")
    }


def load_detector(config: ExperimentConfig, checkpoint: str | Path | None, device="cpu"):
    """The experiment's detector, with weights from ``checkpoint`` (or random when None)."""
    detector, _ = build_model(config)
    if checkpoint is not None:
        state = load_checkpoint(checkpoint, map_location="cpu")
        try:
            detector.load_state_dict(state["model"])
        except (RuntimeError, KeyError) as err:
            first = str(err).strip().splitlines()[0]
            raise CheckpointError(
                f"checkpoint {checkpoint}: does not match config {config.name!r} ({first})"
            ) from None
    return detector.to(resolve_device(device) if isinstance(device, str) else device).eval()


def write_json(path: str | Path, data) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_jsonable(data), indent=2))
    return path


def _jsonable(data):
    if isinstance(data, dict):
        return {str(k): _jsonable(v) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [_jsonable(v) for v in data]
    if isinstance(data, float) and not math.isfinite(data):
        return None
    if torch.is_tensor(data):
        return _jsonable(data.tolist())
    return data
