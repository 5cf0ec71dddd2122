"""`eon predict`: detect objects in a point-cloud file, or a folder of them, with a trained checkpoint.

The experiment config comes from the checkpoint (the trainer stores it under ``"config"``)
unless one is given. The cloud goes through the experiment's evaluation transform (resample to
``data.num_points``, repeating points of a smaller cloud; height feature), the detector runs,
and the detections scoring at least ``score_threshold`` are written as JSON::

    {"input": path, "frame": "scene (z up)",
     "boxes": [{"center": [x, y, z], "size": [dx, dy, dz], "yaw": a, "label": name, "score": s}, ...]}

sorted by descending score. Boxes are in the frame of the input file, which the detector takes to
be the scene frame (z up, metres; DESIGN.md). A model trained on your own data (`eon.data.readers.custom`)
knows its files' up axis and units: it converts the cloud into the scene frame and writes boxes
back in the file's frame (``"frame": "input file (y up, mm)"``, say); ``labels=`` also writes them
in the custom label format (``CLASS CX CY CZ DX DY DZ YAW SCORE`` per line), which `eon eval
--predictions` scores and `eon prepare custom` takes back as labels. `predict_folder` does every
cloud of a folder, writing one file per scene.

Outdoor models (KITTI / procedural streets) read a LiDAR scan in its own frame (x forward, y left,
z up; ``"frame": "lidar (x forward, y left, z up)"``) with one intensity column (``--features 1``
for a KITTI ``.bin``). Given the frame's KITTI calib, the scan is first cropped to the camera's
view (as KITTI training crops it), and the detections can also be written as a KITTI label_2
results file (camera-frame boxes, 2D boxes and alpha from the calib).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch

from eon.config import apply_overrides
from eon.data.collate import collate_scenes
from eon.data.readers.custom import boxes_from_scene, points_from_scene, points_to_scene, scale_problem
from eon.data.readers.kitti import fov_mask, read_calib
from eon.data.io.pointcloud import read_point_cloud, write_box_wireframes_ply
from eon.data.schema import make_scene
from eon.data.datasets import OUTDOOR_DATASETS
from eon.experiment import (
    ExperimentConfig,
    class_names,
    experiment_from_dict,
    load_experiment,
    scene_transform,
)
from eon.pipeline import kitti_detection_frame, load_detector
from eon.eval.kitti import write_label_2
from eon.export_runner import model_features, predictions_header, refuse_overwriting_labels, write_labels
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
    features = model_features(feature_kind(config), features, len(points), source)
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


def feature_kind(config: ExperimentConfig) -> str:
    """The features the experiment's model takes after x y z (a key of `FEATURE_COLUMNS`):
    "intensity" outdoors, "rgb" for a colour model, else "none" (its height feature is computed)."""
    if config.data.dataset in OUTDOOR_DATASETS:
        return "intensity"
    return "rgb" if config.data.use_color else "none"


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
                 score_threshold: float = 0.3, num_features: int | None = None, calib=None, label_2=None,
                 labels=None) -> dict:
    """Run `predict` on the cloud file ``input`` and write the JSON to ``out`` (or print it).

    ``rrd``: also write a rerun recording of the cloud and the boxes; ``ply``: also write the box
    wireframes; ``labels``: a folder to write ``<input stem>.txt`` into, in the label format of
    `eon.data.readers.custom` (with a SCORE column; it can be edited and used as labels). ``num_features``:
    the F of a ``.bin`` file (rows of 3 + F float32); default 3 (RGB) for a colour model, 1
    (intensity) for an outdoor model, ``data.custom.bin_features`` for a custom-data model, else 0.
    A model trained on your own data (``data.dataset: custom``) reads the cloud in its files' up
    axis and units and writes every output but the recording in them too. Outdoor models only:
    ``calib``, the frame's KITTI calib file (crops the scan to the camera's view); ``label_2``, a
    folder to write ``<input stem>.txt`` in KITTI label_2 format (needs ``calib``, or a KITTI
    layout where ``../calib/<stem>.txt`` sits beside the velodyne folder). Returns the JSON document.
    """
    experiment, detector = load_predictor(checkpoint, config, overrides, calib, label_2)
    return _predict_one(experiment, detector, input, out, rrd, ply, labels, score_threshold, num_features,
                        calib, label_2, checkpoint)


def predict_folder(checkpoint, folder, out=None, config=None, rrd=None, ply=None, overrides=(),
                   score_threshold: float = 0.3, num_features: int | None = None, label_2=None, labels=None,
                   progress: bool = True) -> tuple[dict[str, dict], dict[str, str]]:
    """`predict_file` on every point-cloud file of ``folder`` (sorted; files of other kinds are
    skipped), loading the model once. ``out``, ``rrd``, ``ply``, ``labels``, ``label_2`` name
    folders that get ``<scene>.json`` / ``.rrd`` / ``.ply`` / ``.txt`` / ``.txt``. A file that
    cannot be read is reported and the others go on. Returns ({scene: JSON document},
    {file: reason it failed}); progress goes to stderr.
    """
    from eon.data.readers.custom import list_clouds
    from eon.data.readers.prepare import progress_line

    clouds, problems = list_clouds(folder, other_files=False)
    if problems:
        raise ValueError(problems[0])
    if not clouds:
        raise ValueError(f"{folder}: no point cloud files")
    if not any(v is not None for v in (out, rrd, ply, labels, label_2)):
        raise ValueError(f"{folder}: predicting on a folder writes one file per scene; give --labels DIR "
                         "(or --out, --ply, --rrd folders)")
    if labels is not None:  # before any work: ground truth in the way stops the run at once
        for scene in clouds:
            refuse_overwriting_labels(Path(labels) / f"{scene}.txt")
    experiment, detector = load_predictor(checkpoint, config, overrides, None, label_2)
    done, failed = {}, {}
    for i, (scene, path) in enumerate(clouds.items()):
        if progress:
            progress_line("predict", i + 1, len(clouds), path.name)
        outputs = [None if folder_ is None else Path(folder_) / f"{scene}{suffix}"
                   for folder_, suffix in ((out, ".json"), (rrd, ".rrd"), (ply, ".ply"))]
        try:
            done[scene] = _predict_one(experiment, detector, path, *outputs, labels, score_threshold, num_features,
                                       None, label_2, checkpoint, echo=False)
        except ValueError as err:
            failed[str(path)] = str(err)
    return done, failed


def load_predictor(checkpoint, config=None, overrides=(), calib=None, label_2=None):
    """(experiment config, detector in eval mode) of a checkpoint (see `resolve_config`)."""
    state = load_checkpoint(checkpoint, map_location="cpu")
    experiment = resolve_config(state, checkpoint, config, overrides)
    del state
    if experiment.data.dataset not in OUTDOOR_DATASETS and (calib is not None or label_2 is not None):
        raise ValueError(f"--calib and --label-2 are for outdoor (KITTI) models; {experiment.name!r} is an indoor one")
    return experiment, load_detector(experiment, checkpoint)


def _predict_one(experiment, detector, input, out, rrd, ply, labels, score_threshold, num_features, calib,
                 label_2, checkpoint, echo: bool = True) -> dict:
    """Predict on one cloud file and write the outputs asked for; prints the JSON when there is
    no ``out`` and ``echo``. Returns the JSON document."""
    outdoor = experiment.data.dataset in OUTDOOR_DATASETS
    custom = experiment.data.custom if experiment.data.dataset == "custom" else None
    label_file = Path(labels) / f"{Path(input).stem}.txt" if labels is not None else None
    if label_file is not None:
        refuse_overwriting_labels(label_file)
    if num_features is None and Path(input).suffix.lower() == ".bin" and not (outdoor or custom or experiment.data.use_color):
        raise ValueError(f"{input}: a .bin file does not say how many float32 values follow x y z in each point; "
                         "give --features F (0 for x y z only; ScanNet-style x y z r g b: 3)")
    if num_features is None:
        num_features = 3 if experiment.data.use_color else (1 if outdoor else custom.bin_features if custom else 0)
    units = custom.units if custom is not None else "m"
    points, features = read_point_cloud(input, num_features=num_features, units=units)
    if custom is not None:
        points = points_to_scene(points, custom.up_axis, custom.units)
    if not outdoor:
        reason = scale_problem(points)
        if reason:
            read_as = f"read as {custom.units}, {custom.up_axis} up" if custom else "taken as metres"
            print(f"warning: {input}: {reason} ({read_as}): is it in other units than the model's training data?",
                  file=sys.stderr)
    if label_2 is not None and calib is None:
        calib = _calib_beside(input)
    kitti_calib = read_calib(calib) if calib is not None else None
    if kitti_calib is not None:
        inside = fov_mask(points, kitti_calib)
        if not inside.any():
            raise ValueError(f"{input}: no point projects into the camera image of calib {calib}")
        points, features = points[inside], (features[inside] if features is not None else None)
    names = class_names(experiment.data)
    detections = predict(detector, experiment, points, features, score_threshold, source=str(input))
    frame, in_file_frame = (LIDAR_FRAME if outdoor else FRAME), detections
    if custom is not None:
        frame = f"input file ({custom.up_axis} up, {custom.units})"
        in_file_frame = dict(detections, boxes=boxes_from_scene(detections["boxes"].numpy(), custom.up_axis,
                                                                custom.units))
    result = detections_json(input, in_file_frame, names, frame)
    if label_2 is not None:
        result["label_2"] = str(write_detections_label_2(Path(label_2) / f"{Path(input).stem}.txt", detections,
                                                         names, kitti_calib))
    if label_file is not None:
        header = predictions_header(frame, input, f"checkpoint {checkpoint}")
        result["labels"] = str(write_labels(label_file, in_file_frame["boxes"], detections["labels"], names,
                                            detections["scores"], header=header, checksum=True))
    text = json.dumps(result, indent=2)
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(text + "\n")
    elif echo:
        print(text)
    if ply is not None:
        to_file = None if custom is None else (lambda xyz: points_from_scene(xyz, custom.up_axis, custom.units))
        write_box_wireframes_ply(ply, detections["boxes"], detections["labels"], names, corners_to=to_file)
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
