"""Train, evaluate and predict with an experiment config: the glue between config, data, the
detector graph, the trainer, the evaluator and telemetry. The CLI (`eon.cli`) calls these."""

from __future__ import annotations

import json
import math
import warnings
from functools import partial
from pathlib import Path

import torch
from torch.utils.data import DataLoader

from eon.data.collate import collate_scenes
from eon.data.readers.kitti import IMAGE_SHAPE, image_boxes, lidar_to_camera_boxes, observation_angle
from eon.eval.indoor import IndoorEvaluator, format_table
from eon.eval.kitti import KittiEvaluator, format_kitti_table, gt_frame_from_annotations
from eon.data.datasets import OUTDOOR_DATASETS
from eon.experiment import ExperimentConfig, build_dataset, build_model, class_names, config_dict
from eon.train.checkpoint import CheckpointError, load_checkpoint, model_differences
from eon.train.trainer import SeededScenes, Trainer, resolve_device, seed_everything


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
    """The evaluator's JSON-ready dict of ``detector`` on ``dataset``: indoor AP/mAP/AR, or for
    outdoor datasets (`OUTDOOR_DATASETS`) the KITTI protocol (see `evaluate_kitti`)."""
    if config.data.dataset in OUTDOOR_DATASETS:
        return evaluate_kitti(detector, dataset, config, device, max_scenes)
    device = device or next(detector.parameters()).device
    evaluator = IndoorEvaluator(class_names(config.data), config.eval.iou_thresholds)
    for out in _detect(detector, dataset, config, device, max_scenes):
        evaluator.update_batch(out)
    return evaluator.compute()


def _detect(detector, dataset, config: ExperimentConfig, device, max_scenes: int | None):
    """Yield the detector's output batches (on the CPU) over (the first ``max_scenes`` of) ``dataset``."""
    if max_scenes is not None:
        dataset = torch.utils.data.Subset(dataset, range(min(max_scenes, len(dataset))))
    loader = DataLoader(dataset, batch_size=config.eval.batch_size, shuffle=False,
                        collate_fn=make_collate(config.data.max_objects))
    was_training = detector.training
    detector.eval()
    try:
        for batch in loader:
            yield detector(batch.to(device)).to("cpu")
    finally:
        detector.train(was_training)


@torch.no_grad()
def evaluate_kitti(detector, dataset, config: ExperimentConfig, device=None, max_scenes: int | None = None) -> dict:
    """KITTI AP (2D/BEV/3D, AOS; R11 and R40; easy/moderate/hard) on an outdoor dataset.

    Ground truth comes from the underlying dataset's ``frame_annotations(scene_index)``
    (`ProceduralStreet` or `KittiDataset`, found through any wrappers), detections from
    (``detection``, ...) with their image boxes and alpha projected by the frame's ``calib``.
    Returns `KittiEvaluator.compute`'s dict.
    """
    device = device or next(detector.parameters()).device
    source = annotated_dataset(dataset)
    image_shape = getattr(source, "image_shape", IMAGE_SHAPE)
    names = class_names(config.data)
    evaluator = KittiEvaluator(names)
    for out in _detect(detector, dataset, config, device, max_scenes):
        gt_frames, det_frames = [], []
        for scene in out.unbind(0):
            index = int(scene["scene_index"])
            calib = source.calib(index)
            gt_frames.append(gt_frame_from_annotations(source.frame_annotations(index, calib)))
            det = scene["detection"]
            keep = det["mask"]
            det_frames.append(kitti_detection_frame(det["boxes"][keep], det["scores"][keep], det["labels"][keep],
                                                    names, calib, image_shape))
        evaluator.update(gt_frames, det_frames)
    return evaluator.compute()


def annotated_dataset(dataset):
    """The dataset under ``dataset``'s wrappers (``.dataset`` chains) that has ``frame_annotations``."""
    inner = dataset
    while not hasattr(inner, "frame_annotations"):
        if not hasattr(inner, "dataset"):
            raise ValueError(f"{type(dataset).__name__}: no KITTI annotations (frame_annotations) "
                             "for an outdoor evaluation")
        inner = inner.dataset
    return inner


def kitti_detection_frame(boxes, scores, labels, names, calib, image_shape=IMAGE_SHAPE) -> dict:
    """One frame's detections for `KittiEvaluator` / `write_label_2`: lidar ``boxes`` [D,7],
    ``scores`` [D], ``labels`` [D] (indices into ``names``) -> {name, bbox, score, boxes, alpha,
    location, dimensions, rotation_y}: the camera box (label_2 fields) by `lidar_to_camera_boxes`,
    the 2D box bounding the box's projection by ``calib`` clipped to the image (zeros when it is
    not in view), alpha = `observation_angle` of the camera-frame box."""
    boxes = torch.as_tensor(boxes).detach().double().cpu().numpy().reshape(-1, 7)
    location, dimensions, rotation_y = lidar_to_camera_boxes(boxes, calib)
    bbox, _ = image_boxes(boxes, calib, image_shape)
    return {
        "name": [names[int(k)] for k in torch.as_tensor(labels).tolist()],
        "bbox": bbox,
        "score": torch.as_tensor(scores).detach().double().cpu().numpy().reshape(-1),
        "boxes": boxes,
        "alpha": observation_angle(location, rotation_y),
        "location": location,
        "dimensions": dimensions,
        "rotation_y": rotation_y,
    }


def format_results(results: dict, config: ExperimentConfig) -> str:
    """The table of one split's `evaluate` results: the KITTI table (3D R11/R40, BEV R40, AOS R40,
    and 3D R40 at the devkit's loose overlaps) outdoors, the indoor AP table otherwise."""
    if config.data.dataset in OUTDOOR_DATASETS:
        method = {config.model.detector: results}
        return "\n\n".join(format_kitti_table(method, metric, ap, class_names(config.data))
                            for metric, ap in (("3d", "AP11"), ("3d", "AP40"), ("bev", "AP40"), ("aos", "AP40"),
                                               ("3d_loose", "AP40")))
    return format_table(results, class_names(config.data), config.model.detector)


def evaluate_splits(detector, config: ExperimentConfig, device=None) -> dict:
    return {split: evaluate(detector, ds, config, device) for split, ds in eval_datasets(config).items()}


def train(config: ExperimentConfig, run_dir, resume=False, max_steps: int | None = None, telemetry=None) -> dict:
    """Train the experiment's detector in ``run_dir``; evaluates on the eval splits at the end
    (and every ``eval.every_epochs`` epochs). Returns the trainer's summary plus ``eval``.
    The initial weights are drawn from ``train.seed``, so two runs of a config are the same run."""
    seed_everything(config.train.seed)
    detector, loss = build_model(config)
    train_set = build_dataset(config.data, "train", train=True)
    datasets = eval_datasets(config)

    def eval_fn(model, epoch):
        return {split: _summary(evaluate(model, ds, config), config) for split, ds in datasets.items()}

    probe = None
    if telemetry is not None and datasets:
        probe = ProbeScene(telemetry, next(iter(datasets.values())), config.data.max_objects, class_names(config.data))
    trainer = Trainer(
        detector, loss, train_set, make_collate(config.data.max_objects), config.train, run_dir,
        telemetry=telemetry, eval_fn=eval_fn, eval_every_epochs=config.eval.every_epochs or config.train.epochs,
        resolved_config=config_dict(config), on_step=probe,
    )
    summary = trainer.fit(resume=resume, max_steps=max_steps)
    summary["run_dir"] = str(run_dir)
    return summary


class ProbeScene:
    """Trainer ``on_step`` hook: publishes what the detector sees in one fixed scene.

    At step 1 and whenever ``telemetry.config.should_probe(step)``, runs the trainer's detector
    (eval mode, no grad, then back to its previous mode) on ``dataset[0]`` and calls
    ``telemetry.publish_boxes`` with its points [P,3], gt boxes [K,7] and the detections scoring
    above ``score_threshold`` (scene frame). Any failure warns once; nothing raises into training.
    """

    def __init__(self, telemetry, dataset, max_objects: int, class_names, score_threshold: float = 0.3):
        self.telemetry, self.dataset, self.max_objects = telemetry, dataset, max_objects
        self.class_names, self.score_threshold = list(class_names), score_threshold
        self.scene = None  # loaded at the first probe
        self.failed = False

    def __call__(self, trainer, step: int) -> None:
        if not getattr(self.telemetry, "enabled", False):
            return
        if step != 1 and not self.telemetry.config.should_probe(step):
            return
        try:
            self.publish(trainer.model, trainer.device, step)
        except Exception as exc:
            if not self.failed:
                self.failed = True
                warnings.warn(f"probe scene failed at step {step} ({type(exc).__name__}: {exc}); training goes on",
                              stacklevel=2)

    def publish(self, model, device, step: int) -> None:
        if self.scene is None:
            # a SeededScenes load reseeds the global RNGs; harmless, each training step reseeds them
            self.scene = self.dataset[0]
        batch = collate_scenes([self.scene], self.max_objects).to(device)
        was_training = model.training
        model.eval()
        try:
            with torch.no_grad():
                det = model(batch)["detection"][0]
        finally:
            model.train(was_training)
        keep = det["mask"] & (det["scores"] > self.score_threshold)
        gt = self.scene["gt"]
        self.telemetry.publish_boxes(step, self.scene["points"], gt["boxes"], gt["labels"], det["boxes"][keep],
                                     det["labels"][keep], det["scores"][keep], self.class_names)


def _summary(results: dict, config: ExperimentConfig) -> dict:
    """The headline numbers of an evaluation (full per-class results stay in the JSON)."""
    if config.data.dataset in OUTDOOR_DATASETS:
        return kitti_summary(results)
    return {k: v for k, v in results.items() if k.startswith(("mAP@", "AR@"))} | {
        k: v for k, v in results.items() if k.startswith("AP@")
    }


def kitti_summary(results: dict) -> dict:
    """{"<class>/3d_R11_moderate": %, "<class>/3d_R40_moderate": %, "mAP/3d_R40_moderate": %}
    from `evaluate_kitti` results (classes without ground truth are left out of the mean)."""
    out = {}
    for cls, metrics in results.items():
        for ap in ("AP11", "AP40"):
            out[f"{cls}/3d_R{ap[2:]}_moderate"] = metrics["3d"][ap]["moderate"]
    values = [v for k, v in out.items() if k.endswith("R40_moderate") and v is not None]
    out["mAP/3d_R40_moderate"] = sum(values) / len(values) if values else None
    return out


def load_detector(config: ExperimentConfig, checkpoint: str | Path | None, device="cpu"):
    """The experiment's detector, with weights from ``checkpoint`` (or drawn from ``train.seed``)."""
    seed_everything(config.train.seed)
    detector, _ = build_model(config)
    if checkpoint is not None:
        state = load_checkpoint(checkpoint, map_location="cpu")
        try:
            detector.load_state_dict(state["model"])
        except (RuntimeError, KeyError) as err:
            lines = [line.strip() for line in str(err).strip().splitlines() if line.strip()]
            detail = lines[1] if len(lines) > 1 and lines[0].startswith("Error(s) in loading") else lines[0]
            differences = model_differences(state.get("config"), config_dict(config))
            raise CheckpointError(
                f"checkpoint {checkpoint}: does not match config {config.name!r} "
                f"({'; '.join(differences) + '; ' if differences else ''}{detail[:300]})"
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
