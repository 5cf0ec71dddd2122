"""`eon verify`: the equivariance contract checked on a real model and real scenes.

Scene level (exact): run a batch of procedural scenes (rooms indoors, streets outdoors) and the
same scenes rotated by every element g_m of C_N. For an equivariant detector the seed features of
the rotated scene are the original ones rolled by m along the group axis, and every proposal box
is the original box rotated by g_m (centre rotated, yaw + 2*pi*m/N, same size, same scores). The
report gives the worst deviation of each quantity; `passed` when all are within ``tolerance``.
Plain VoteNet or PointRCNN fails this by a wide margin (its boxes do not rotate with the scene),
so the check can fail.

Object level (the paper's Fig. 1): rotate ONE object in place by angles that are not group
elements, leaving the rest of the scene fixed, and measure how much the predicted box of that
object changes its size (mean relative L1 change). An object-level equivariant detector keeps the
size; this is approximate for any detector and is reported, not asserted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from tensordict import TensorDict

from eon.geometry.group import rotate_boxes_by_element, rotate_points_by_element, rotate_points_yaw, wrap_angle
from eon.geometry.iou import box_iou_3d

OBJECT_ANGLES_DEG = (15.0, 30.0, 45.0, 60.0, 75.0, 120.0, 165.0)


@dataclass
class EquivarianceReport:
    num_rotations: int
    num_scenes: int
    seed_feature: float = 0.0  # max |f_rot - roll(f)| / max |f|
    seed_index_mismatch: float = 0.0  # fraction of seed indices that differ
    center: float = 0.0  # metres
    size: float = 0.0  # metres
    yaw: float = 0.0  # radians, mod 2*pi
    objectness: float = 0.0
    class_probs: float = 0.0
    object_size_change: float | None = None  # mean relative size change of a rotated object
    object_angles_deg: tuple[float, ...] = field(default_factory=tuple)
    tolerance: float = 1e-4

    @property
    def worst(self) -> float:
        return max(self.seed_feature, self.center, self.size, self.yaw, self.objectness, self.class_probs)

    @property
    def passed(self) -> bool:
        return self.worst <= self.tolerance and self.seed_index_mismatch == 0.0

    def format(self, title: str = "") -> str:
        rows = [
            ("seed features (relative, group-shifted)", self.seed_feature),
            ("seed indices differing (fraction)", self.seed_index_mismatch),
            ("box centres (m)", self.center),
            ("box sizes (m)", self.size),
            ("box yaw (rad, mod 2pi)", self.yaw),
            ("objectness", self.objectness),
            ("class probabilities", self.class_probs),
        ]
        lines = [title] if title else []
        lines.append(f"scene rotated by every element of C_{self.num_rotations}, {self.num_scenes} scenes: worst deviation")
        lines += [f"  {name:<42} {value:.3e}" for name, value in rows]
        if self.object_size_change is not None:
            angles = ", ".join(f"{a:g}" for a in self.object_angles_deg)
            lines.append(f"one object rotated in place ({angles} deg): mean relative box-size change {self.object_size_change:.4f}")
        verdict = "PASS" if self.passed else "FAIL"
        lines.append(f"{verdict}: worst {self.worst:.3e} (tolerance {self.tolerance:g})")
        return "\n".join(lines)


def rotate_batch(batch: TensorDict, k: int, num_rotations: int) -> TensorDict:
    """The batch with every scene rotated by group element k (points and gt boxes; the height
    feature is rotation invariant)."""
    out = batch.clone()
    out["points"] = rotate_points_by_element(batch["points"], k, num_rotations)
    out["gt", "boxes"] = rotate_boxes_by_element(batch["gt", "boxes"], k, num_rotations)
    return out


def _yaw_error(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return wrap_angle(a - b).abs()


@torch.no_grad()
def scene_equivariance(detector, batch: TensorDict, num_rotations: int, tolerance: float = 1e-4) -> EquivarianceReport:
    """Worst deviations of the detector's outputs from the contract over C_N (see module doc)."""
    detector.eval()
    base = detector(batch.clone())
    report = EquivarianceReport(num_rotations, batch.batch_size[0], tolerance=tolerance)
    feature_scale = base["seed", "features_eqv"].abs().max().clamp_min(1e-12)
    for k in range(1, num_rotations):
        out = detector(rotate_batch(batch, k, num_rotations))
        expected_features = torch.roll(base["seed", "features_eqv"], k, dims=-1)
        report.seed_feature = max(report.seed_feature, float((out["seed", "features_eqv"] - expected_features).abs().max() / feature_scale))
        report.seed_index_mismatch = max(
            report.seed_index_mismatch, float((out["seed", "index"] != base["seed", "index"]).float().mean())
        )
        expected = rotate_boxes_by_element(base["proposal", "boxes"], k, num_rotations)
        boxes = out["proposal", "boxes"]
        report.center = max(report.center, float((boxes[..., :3] - expected[..., :3]).abs().max()))
        report.size = max(report.size, float((boxes[..., 3:6] - expected[..., 3:6]).abs().max()))
        report.yaw = max(report.yaw, float(_yaw_error(boxes[..., 6], expected[..., 6]).max()))
        report.objectness = max(report.objectness, float((out["proposal", "objectness"] - base["proposal", "objectness"]).abs().max()))
        report.class_probs = max(report.class_probs, float((out["proposal", "class_probs"] - base["proposal", "class_probs"]).abs().max()))
    return report


def rotate_object(scene: TensorDict, instance_id: int, angle: float) -> TensorDict:
    """One scene [unbatched] with object ``instance_id`` turned by ``angle`` about its box's
    vertical axis (its points and its box); everything else unchanged."""
    out = scene.clone()
    box = scene["gt", "boxes"][instance_id]
    mine = scene["instance"] == instance_id
    angle_t = torch.tensor(angle, dtype=box.dtype)
    out["points"][mine] = rotate_points_yaw(scene["points"][mine] - box[:3], angle_t) + box[:3]
    out["gt", "boxes"][instance_id, 6] = wrap_angle(box[6] + angle_t)
    return out


def _matching_proposal(out: TensorDict, box: torch.Tensor) -> torch.Tensor:
    """The proposal box [7] of scene 0 best overlapping ``box`` (highest 3D IoU x objectness)."""
    proposals = out["proposal", "boxes"][0]
    iou = box_iou_3d(proposals, box[None])[:, 0]
    score = iou * out["proposal", "objectness"][0]
    return proposals[int(score.argmax())]


@torch.no_grad()
def object_size_change(detector, scene: TensorDict, instance_id: int, angles_deg=OBJECT_ANGLES_DEG) -> float:
    """Mean relative L1 change of the predicted size of one object turned in place.

    ``scene`` is one collated scene (batch of 1) already resampled and featurised; the height
    feature is invariant to the turn, so the same features are kept.
    """
    detector.eval()
    single = scene[0]
    reference = _matching_proposal(detector(scene.clone()), single["gt", "boxes"][instance_id])
    changes = []
    for degrees in angles_deg:
        turned = rotate_object(single, instance_id, math.radians(degrees)).unsqueeze(0)
        predicted = _matching_proposal(detector(turned), turned[0]["gt", "boxes"][instance_id])
        changes.append(float(((predicted[3:6] - reference[3:6]).abs() / reference[3:6]).mean()))
    return sum(changes) / len(changes)


def pick_probe_object(scene: TensorDict, label: int | None = None) -> int:
    """The object of scene 0 with the most points among classes without rotational symmetry
    (and of class ``label`` when given)."""
    single = scene[0]
    valid = single["gt", "mask"] & (single["gt", "symmetry"] == 0)
    if label is not None:
        valid = valid & (single["gt", "labels"] == label)
    counts = torch.bincount(single["instance"][single["instance"] >= 0], minlength=valid.shape[0])[: valid.shape[0]]
    counts = torch.where(valid, counts, torch.full_like(counts, -1))
    if int(counts.max()) <= 0:
        which = "without rotational symmetry" if label is None else f"of class {label} without rotational symmetry"
        raise ValueError(f"the probe scene has no object {which}")
    return int(counts.argmax())


def probe_label(config) -> int | None:
    """The class of the object-level probe: Car for outdoor configs, any class indoors."""
    from eon.data.datasets import OUTDOOR_DATASETS
    from eon.experiment import class_names

    return class_names(config.data).index("Car") if config.data.dataset in OUTDOOR_DATASETS else None


def probe_batch(config, num_scenes: int = 2) -> TensorDict:
    """Validation scenes prepared as the experiment's model expects them (resampled to
    ``data.num_points``, no augmentation), collated into one batch: procedural rooms (height
    feature) for indoor configs, procedural streets (intensity feature) for outdoor ones."""
    from dataclasses import replace

    from eon.data.collate import collate_scenes
    from eon.data.datasets import OUTDOOR_DATASETS
    from eon.experiment import build_dataset
    from eon.train.trainer import SeededScenes

    if num_scenes < 1:
        raise ValueError(f"need at least one scene to verify, got {num_scenes}")
    outdoor = config.data.dataset in OUTDOOR_DATASETS
    data = replace(config.data, dataset="procedural_street" if outdoor else "procedural", root=None, use_color=False)
    dataset = SeededScenes(build_dataset(data, "val", train=False), config.train.seed, 0)
    return collate_scenes([dataset[i] for i in range(num_scenes)], config.data.max_objects)


def verify(detector, batch: TensorDict, num_rotations: int, tolerance: float = 1e-4,
           angles_deg=OBJECT_ANGLES_DEG, label: int | None = None) -> EquivarianceReport:
    """The full report: scene-level deviations over C_N and the object-level size change (of
    the best-seen object of class ``label``, any class when None; see `probe_label`)."""
    report = scene_equivariance(detector, batch, num_rotations, tolerance)
    probe = batch[:1]
    report.object_size_change = object_size_change(detector, probe, pick_probe_object(probe, label), angles_deg)
    report.object_angles_deg = tuple(angles_deg)
    return report


