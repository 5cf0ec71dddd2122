"""`eon export`: a trained detector as a torch.export program (``.pt2``) that runs with torch alone.

The program is the detector's inference graph for one cloud, post-processing included:

    program(points [P,3], features [P,F]) -> {"boxes" [D,7], "scores" [D], "labels" long [D],
                                              "mask" bool [D], and the `CHECKED` keys}

``points``: the cloud resampled to ``data.num_points`` (scene frame: z up, metres); ``features``:
the columns of `FEATURE_COLUMNS` [feature kind] (none, RGB in [0,1], intensity); the rest of the
evaluation transform (the height feature) is inside. The detections are (detection, ...) of the
graph: D = R*C (per-class copies) or R rows, the kept ones first by descending score, ``mask``
False on the zero padding. Boxes ``(cx, cy, cz, dx, dy, dz, yaw)``, full sizes, yaw CCW about +z.

Traced, the graph takes eon.ops' torch path (numba and numpy cannot be traced; the indices are
the same), FPS and greedy NMS are one scan step each (`eon.ops.scan_steps`), and the IoU and NMS
work in fixed shapes. What `eon predict` does around the detector (read the file, the seeded
resampling, the score threshold, the label lines) is `eon.export_runner`, which imports only
torch and numpy; `export_file` checks the program against `eon.predict.predict` on a procedural
room and its C_N equivariance (`eon.verify.add_rotation`) before writing it.

Refused (`unexportable`): PointRCNN, whose RoI selection runs greedy BEV NMS over the
``num_candidates`` best stage-one boxes (9000 for KITTI) and stops at ``num_rois`` survivors: data-
dependent shapes, whose fixed-shape form (the full [9000, 9000] BEV IoU matrix, as `nms_keep_mask`
builds) is not written (with one, the rest of its graph traces); a model of your own data whose files are not z up in metres (the runner takes scene-frame clouds);
the oracle ablations (their suspension reads the ground truth). Any other stage that does not
trace is named in the error.
"""

from __future__ import annotations

import json
import logging
import math
import sys
import traceback
from dataclasses import dataclass, replace
from pathlib import Path

import torch
from tensordict import TensorDict
from torch import nn

from eon.data.datasets import DATASETS
from eon.data.transforms import ResamplePoints
from eon.experiment import ExperimentConfig, class_names, load_experiment, scene_transform
from eon.export_runner import FEATURE_COLUMNS, METADATA, detect, program_inputs
from eon.geometry.group import rotate_points_by_element
from eon.models import family_name
from eon.pipeline import load_detector
from eon.predict import FRAME, feature_kind, predict
from eon.verify import EquivarianceReport, add_rotation

# what the program returns besides the detections, for the equivariance check (`add_rotation`)
CHECKED = (("seed", "features_eqv"), ("seed", "index"), ("proposal", "boxes"), ("proposal", "objectness"),
           ("proposal", "class_probs"))
DETECTION_KEYS = ("boxes", "scores", "labels", "mask")


class DetectorProgram(nn.Module):
    """The detector on one resampled cloud, in plain tensors: what `export_detector` traces.

    points [P,3], features [P,F] -> {"boxes" [D,7], "scores" [D], "labels" [D], "mask" [D],
    "seed/features_eqv" [S,C,G], "seed/index" [S], "proposal/boxes" [R,7], "proposal/objectness"
    [R], "proposal/class_probs" [R,C]} (module docstring)."""

    def __init__(self, detector, config: ExperimentConfig):
        super().__init__()
        steps = scene_transform(config.data, train=False).transforms
        if not isinstance(steps[0], ResamplePoints):
            raise ValueError(f"{config.name}: the evaluation transform does not start by resampling")
        if config.data.ground_share is not None:  # the runner draws uniformly (resample_index)
            raise ValueError(f"{config.name}: data.ground_share is set; the export runner resamples uniformly, "
                             "so its boxes would not be eon predict's (export a config without it)")
        self.detector, self.steps = detector.eval(), steps[1:]  # the resampling is the runner's

    def forward(self, points: torch.Tensor, features: torch.Tensor) -> dict[str, torch.Tensor]:
        scene = TensorDict({"points": points, "point_features": features}, batch_size=[])
        for step in self.steps:
            scene = step(scene)
        out = scene.unsqueeze(0)
        for stage, module in self.detector.module.items():  # the graph's stages, in order
            out = module(out)
        out = out[0]
        result = {key: out["detection", key] for key in DETECTION_KEYS}
        return result | {"/".join(key): out[key] for key in CHECKED}


def unexportable(config: ExperimentConfig) -> str | None:
    """Why ``config``'s detector cannot be exported (one line), or None."""
    if family_name(config.model.detector) == "pointrcnn":
        n = config.model.num_candidates
        return (f"{config.model.detector}: PointRCNN's RoI selection (greedy BEV NMS over the {n} best stage-one "
                f"boxes, stopping after {config.model.num_rois} survivors) has data-dependent shapes, and its "
                f"fixed-shape form, the full [{n}, {n}] BEV IoU matrix, is not written; the VoteNet and Group-Free "
                "families export")
    if getattr(config.model, "oracle_orientation", False) or getattr(config.model, "oracle_segmentation", False):
        return (f"{config.name} is an oracle ablation: its suspension reads the ground truth (instance labels), "
                "which a deployed detector does not have")
    if config.data.dataset == "custom" and (config.data.custom.up_axis, config.data.custom.units) != ("z", "m"):
        custom = config.data.custom
        return (f"{config.name} reads its files {custom.up_axis} up in {custom.units}; the exported program takes "
                "scene-frame clouds (z up, metres): convert them (eon.data.readers.custom.points_to_scene) and "
                "export a config with data.custom.up_axis=z data.custom.units=m")
    return None


def export_detector(config: ExperimentConfig, detector, example: tuple[torch.Tensor, torch.Tensor]):
    """The `torch.export.ExportedProgram` of `DetectorProgram` (example: points [P,3], features [P,F]);
    ValueError naming the reason for a detector that `unexportable` refuses."""
    reason = unexportable(config)
    if reason:
        raise ValueError(f"cannot export: {reason}")
    program = DetectorProgram(detector, config)
    try:
        with torch.no_grad():
            return torch.export.export(program, example, strict=False)
    except Exception as err:  # noqa: BLE001 - torch.export's many error types: one line naming the stage
        stage = next((frame.f_locals.get("stage") for frame, _ in traceback.walk_tb(err.__traceback__)
                      if frame.f_code is DetectorProgram.forward.__code__), None)
        detail = next((line.strip() for line in str(err).splitlines() if line.strip()), "")
        raise ValueError(f"cannot export {config.model.detector}: its stage {stage!r} does not trace "
                         f"({type(err).__name__}: {detail[:300]})") from err


def metadata(config: ExperimentConfig, checkpoint) -> dict:
    """What the runner needs besides the graph (stored as `METADATA` in the ``.pt2``)."""
    kind = feature_kind(config)
    custom = config.data.custom if config.data.dataset == "custom" else None
    return {
        "config": config.name, "detector": config.model.detector, "checkpoint": str(checkpoint),
        "classes": list(class_names(config.data)), "num_points": config.data.num_points, "seed": config.train.seed,
        "feature_kind": kind, "features": FEATURE_COLUMNS[kind], "torch": torch.__version__,
        "frame": FRAME if custom is None else f"input file ({custom.up_axis} up, {custom.units})",
    }


def probe_cloud(config: ExperimentConfig) -> tuple[torch.Tensor, torch.Tensor | None]:
    """A procedural validation room as a raw cloud (points [N,3], features [N,F] or None) with
    the features the model takes (mid-grey RGB for a colour model: the rooms have no colour)."""
    data = replace(config.data, dataset="procedural", root=None, use_color=False)
    points = DATASETS["procedural"].scenes(data, "val")[0]["points"]
    width = FEATURE_COLUMNS[feature_kind(config)]
    return points, (torch.full((len(points), width), 0.5) if width else None)


@dataclass
class ExportCheck:
    """`check_program`'s result: the exported program against `eon.predict.predict` on one cloud
    (detection counts, the largest box / score difference, whether every label agrees) and its
    scene-level equivariance report over C_N."""

    detections: int
    program_detections: int
    box_difference: float
    score_difference: float
    labels_equal: bool
    equivariance: EquivarianceReport

    @property
    def matches(self) -> bool:
        return (self.detections == self.program_detections and self.labels_equal
                and max(self.box_difference, self.score_difference) <= 1e-4)

    def format(self) -> str:
        agree = "same labels" if self.labels_equal else "LABELS DIFFER"
        lines = [f"exported vs eon predict on a procedural room: {self.program_detections} / {self.detections} "
                 f"detections, max box difference {self.box_difference:.1e}, max score difference "
                 f"{self.score_difference:.1e}, {agree}"]
        report = self.equivariance
        verdict = "exact" if report.passed else "not equivariant"
        lines.append(f"exported program, room rotated by every element of C_{report.num_rotations}: worst deviation "
                     f"{report.worst:.1e} (seed indices differing {report.seed_index_mismatch:.0%}): {verdict}")
        return "\n".join(lines)


def program_equivariance(program, meta: dict, points, features, num_rotations: int,
                         tolerance: float = 1e-4) -> EquivarianceReport:
    """`eon verify`'s scene-level report on the exported ``program`` (a callable module): the
    cloud resampled as the runner does (`program_inputs`), then rotated by every element of C_N."""
    points, features = program_inputs(meta, points, features)
    report = EquivarianceReport(num_rotations, 1, tolerance=tolerance)
    with torch.no_grad():
        base = _checked(program(points, features))
        for k in range(1, num_rotations):
            add_rotation(report, base, _checked(program(rotate_points_by_element(points, k, num_rotations), features)), k)
    return report


def _checked(out: dict) -> dict:
    """The program's `CHECKED` outputs under their graph keys, as `add_rotation` reads them."""
    return {key: out["/".join(key)] for key in CHECKED}


def check_program(program, meta: dict, config: ExperimentConfig, detector, num_rotations: int) -> ExportCheck:
    """Run the exported ``program`` and ``detector`` (eagerly, by `eon.predict.predict`) on
    `probe_cloud`, every detection kept, and measure the program's equivariance."""
    points, features = probe_cloud(config)
    eager = predict(detector, config, points, features, score_threshold=0.0)
    exported = detect(program, meta, points, features, score_threshold=0.0)
    same_count = len(eager["boxes"]) == len(exported["boxes"])
    return ExportCheck(
        detections=len(eager["boxes"]), program_detections=len(exported["boxes"]),
        box_difference=_max_difference(eager["boxes"], exported["boxes"]) if same_count else math.inf,
        score_difference=_max_difference(eager["scores"], exported["scores"]) if same_count else math.inf,
        labels_equal=same_count and torch.equal(eager["labels"], exported["labels"]),
        equivariance=program_equivariance(program, meta, points, features, num_rotations),
    )


def _max_difference(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max()) if a.numel() else 0.0


def export_file(config_name, checkpoint, out, overrides=(), num_rotations: int | None = None) -> ExportCheck:
    """`eon export`: load ``checkpoint`` with the experiment ``config_name`` (+ ``overrides``),
    export its detector, check the program (`check_program`) and write it to ``out`` with its
    `metadata`. ValueError when the detector cannot be exported or the program's detections
    differ from `eon predict`'s (nothing is written then)."""
    config = load_experiment(config_name, list(overrides))
    reason = unexportable(config)
    if reason:
        raise ValueError(f"cannot export: {reason}")
    detector = load_detector(config, checkpoint)
    meta = metadata(config, checkpoint)
    example = program_inputs(meta, *probe_cloud(config))
    print(f"exporting {config.name} ({config.model.detector}, {config.data.num_points} points) ...", file=sys.stderr)
    exported = export_detector(config, detector, example)
    n = num_rotations or (config.model.num_rotations if config.model.num_rotations > 1 else 4)
    check = check_program(exported.module(), meta, config, detector, n)
    if not check.matches:
        raise ValueError(f"the exported program's detections differ from eon predict's: {check.format()}")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    serde = logging.getLogger("torch._export.serde.serialize")  # warns of each scan's empty list of extra inputs
    level = serde.level
    serde.setLevel(logging.ERROR)
    try:
        torch.export.save(exported, str(out), extra_files={METADATA: json.dumps(meta)})
    finally:
        serde.setLevel(level)
    return check
