"""`eon predict`: detect objects in one point-cloud file with a trained checkpoint.

The experiment config comes from the checkpoint (the trainer stores it under ``"config"``)
unless one is given. The cloud goes through the experiment's evaluation transform (resample to
``data.num_points``, repeating points of a smaller cloud; height feature), the detector runs,
and the detections scoring at least ``score_threshold`` are written as JSON::

    {"input": path, "frame": "scene (z up)",
     "boxes": [{"center": [x, y, z], "size": [dx, dy, dz], "yaw": a, "label": name, "score": s}, ...]}

sorted by descending score. Boxes are in the frame of the input file, which the detector takes to
be the scene frame (z up, metres; DESIGN.md).

Outdoor models (KITTI / procedural streets) read a LiDAR scan in its own frame (x forward, y left,
z up; ``"frame": "lidar (x forward, y left, z up)"``) with one intensity column (``--features 1``
for a KITTI ``.bin``). Given the frame's KITTI calib, the scan is first cropped to the camera's
view (as KITTI training crops it), and the detections can also be written as a KITTI label_2
results file (camera-frame boxes, 2D boxes and alpha from the calib).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from eon.config import apply_overrides
from eon.data.collate import collate_scenes
from eon.data.kitti import fov_mask, read_calib
from eon.data.pointcloud_io import read_point_cloud, write_box_wireframes_ply
from eon.data.schema import make_scene
from eon.experiment import (
    OUTDOOR_DATASETS,
    ExperimentConfig,
    class_names,
    experiment_from_dict,
    load_experiment,
    scene_transform,
)
from eon.pipeline import kitti_detection_frame, load_detector
from eon.eval.kitti import write_label_2
from eon.train.checkpoint import CheckpointError, load_checkpoint

FRAME = "scene (z up)"
LIDAR_FRAME = "lidar (x forward, y left, z up)"


@torch.no_grad()
def predict(detector, config: ExperimentConfig, points, features=None, score_threshold: float = 0.0,
            source: str = "<points>", seed: int | None = None) -> dict:
    """Detections in one cloud: {"boxes" [D,7], "scores" [D], "labels" long [D]}, by descending score.

    points [N,3] (scene frame), features [N,F] or None; a colour model (``config.data.use_color``)
    takes the first 3 feature columns as RGB in [0,1], a geometry-only model ignores them; an
    outdoor model takes the first feature column as the intensity.
    The resampling is seeded by ``seed`` (default ``config.train.seed``), so the same input gives
    the same detections; it runs under ``torch.random.fork_rng``, leaving the global RNG as it was.
    """
    if config.data.dataset in OUTDOOR_DATASETS:
        if features is None or np.shape(features)[-1] < 1:
            raise ValueError(f"{source}: the model takes a per-point intensity but the cloud has no feature column "
                             "(a KITTI .bin needs --features 1)")
        features = torch.as_tensor(features, dtype=torch.float32)[:, :1]
    elif config.data.use_color:
        if features is None or np.shape(features)[-1] < 3:
            raise ValueError(f"{source}: the model uses colour (data.use_color) but the cloud has no RGB")
        features = torch.as_tensor(features, dtype=torch.float32)[:, :3]
        if features.numel() and (features.min() < 0 or features.max() > 1):
            raise ValueError(f"{source}: RGB features must be in [0, 1] (first 3 feature columns)")
    scene = make_scene(points, features, source=source)
    transform = scene_transform(config.data, train=False)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.train.seed if seed is None else seed)
        scene = transform(scene)
    batch = collate_scenes([scene], max_objects=1)
    device = next(detector.parameters()).device
    was_training = detector.training
    detector.eval()
    out = detector(batch.to(device)).to("cpu")
    detector.train(was_training)
    det = out["detection"][0]
    keep = det["mask"] & (det["scores"] >= score_threshold)
    order = torch.argsort(det["scores"][keep], descending=True, stable=True)
    return {
        "boxes": det["boxes"][keep][order],
        "scores": det["scores"][keep][order],
        "labels": det["labels"][keep][order],
    }


def resolve_config(checkpoint_state: dict, checkpoint, config=None, overrides=()) -> ExperimentConfig:
    """The experiment of a checkpoint: ``config`` (a file or shipped name) when given, else the
    one stored in the checkpoint; ``overrides`` (key=value) apply to either."""
    if config is not None:
        return load_experiment(config, list(overrides))
    stored = checkpoint_state.get("config")
    if not isinstance(stored, dict) or "model" not in stored or "data" not in stored:
        raise CheckpointError(
            f"checkpoint {checkpoint}: stores no experiment config (written before configs were saved, "
            "or not by `eon train`); pass --config"
        )
    data = apply_overrides(stored, list(overrides))
    return experiment_from_dict(data, source=f"config stored in checkpoint {checkpoint}")


def detections_json(input_path, detections: dict, names, frame: str = FRAME) -> dict:
    """The JSON document of `predict`'s detections (see the module docstring)."""
    boxes = []
    for box, score, label in zip(detections["boxes"].tolist(), detections["scores"].tolist(),
                                 detections["labels"].tolist()):
        boxes.append({"center": box[:3], "size": box[3:6], "yaw": box[6], "label": names[label], "score": score})
    return {"input": str(input_path), "frame": frame, "boxes": boxes}


def predict_file(checkpoint, input, out=None, config=None, rrd=None, ply=None, overrides=(),
                 score_threshold: float = 0.3, num_features: int | None = None, calib=None, label_2=None) -> dict:
    """Run `predict` on the cloud file ``input`` and write the JSON to ``out`` (or print it).

    ``rrd``: also write a rerun recording of the cloud and the boxes; ``ply``: also write the box
    wireframes. ``num_features``: the F of a ``.bin`` file (rows of 3 + F float32); default 3
    (RGB) for a colour model, 1 (intensity) for an outdoor model, else 0. Outdoor models only:
    ``calib``, the frame's KITTI calib file (crops the scan to the camera's view); ``label_2``, a
    folder to write ``<input stem>.txt`` in KITTI label_2 format (needs ``calib``, or a KITTI
    layout where ``../calib/<stem>.txt`` sits beside the velodyne folder). Returns the JSON document.
    """
    state = load_checkpoint(checkpoint, map_location="cpu")
    experiment = resolve_config(state, checkpoint, config, overrides)
    del state
    outdoor = experiment.data.dataset in OUTDOOR_DATASETS
    if not outdoor and (calib is not None or label_2 is not None):
        raise ValueError(f"--calib and --label-2 are for outdoor (KITTI) models; {experiment.name!r} is an indoor one")
    if num_features is None:
        num_features = 3 if experiment.data.use_color else (1 if outdoor else 0)
    points, features = read_point_cloud(input, num_features=num_features)
    if label_2 is not None and calib is None:
        calib = _calib_beside(input)
    kitti_calib = read_calib(calib) if calib is not None else None
    if kitti_calib is not None:
        inside = fov_mask(points, kitti_calib)
        if not inside.any():
            raise ValueError(f"{input}: no point projects into the camera image of calib {calib}")
        points, features = points[inside], (features[inside] if features is not None else None)
    detector = load_detector(experiment, checkpoint)
    names = class_names(experiment.data)
    detections = predict(detector, experiment, points, features, score_threshold, source=str(input))
    result = detections_json(input, detections, names, LIDAR_FRAME if outdoor else FRAME)
    if label_2 is not None:
        result["label_2"] = str(write_detections_label_2(Path(label_2) / f"{Path(input).stem}.txt", detections,
                                                         names, kitti_calib))
    text = json.dumps(result, indent=2)
    if out is None:
        print(text)
    else:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(text + "\n")
    if ply is not None:
        write_box_wireframes_ply(ply, detections["boxes"], detections["labels"], names)
    if rrd is not None:
        write_recording(rrd, points, features, detections, names)
    return result


def _calib_beside(input) -> Path:
    """``<frame dir>/../calib/<stem>.txt`` of a KITTI velodyne file, or ValueError asking for --calib."""
    path = Path(input).resolve().parent.parent / "calib" / f"{Path(input).stem}.txt"
    if not path.is_file():
        raise ValueError(f"{input}: --label-2 needs the frame's calib; pass --calib FILE (not found at {path})")
    return path


def write_detections_label_2(path, detections: dict, names, calib) -> Path:
    """Write `predict`'s lidar-frame detections as a KITTI label_2 results file; detections whose
    box does not project into the image are left out (KITTI results hold image objects only)."""
    frame = kitti_detection_frame(detections["boxes"], detections["scores"], detections["labels"], names, calib)
    bbox = frame["bbox"]
    visible = (bbox[:, 2] > bbox[:, 0]) & (bbox[:, 3] > bbox[:, 1])
    frame = {k: ([v[i] for i in np.flatnonzero(visible)] if k == "name" else v[visible]) for k, v in frame.items()}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_label_2(path, frame)
    return path


def write_recording(path, points, features, detections: dict, names) -> Path:
    """A rerun ``.rrd`` with the cloud (RGB when ``features`` has 3 columns in [0,1]) and the
    predicted boxes under ``scene/`` (entity layout of `dashboards.scene.log_scene`)."""
    import rerun as rr

    from dashboards.scene import log_scene

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    colors = None
    if features is not None and features.shape[1] >= 3 and features[:, :3].min() >= 0 and features[:, :3].max() <= 1:
        colors = features[:, :3]
    rec = rr.RecordingStream("eon_predict")
    rec.save(path)
    rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    log_scene(rec, "scene", points, list(names), pred_boxes=detections["boxes"].numpy(),
              pred_labels=detections["labels"].numpy(), pred_scores=detections["scores"].numpy(),
              point_colors=colors)
    rec.flush()
    rec.disconnect()
    return path
