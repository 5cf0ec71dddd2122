"""`eon verify`: the equivariance contract checked on a real model and real scenes.

Scene level (exact): run a batch of procedural scenes (rooms indoors, streets outdoors) and the
same scenes rotated by every element g_m of C_N. For an equivariant detector the seed features of
the rotated scene are the original ones rolled by m along the group axis, and every proposal box
is the original box rotated by g_m (centre rotated, yaw + 2*pi*m/N, same size, same scores). The
report gives the worst deviation of each quantity; `passed` when all are within ``tolerance``.
Plain VoteNet or PointRCNN fails this by a wide margin (its boxes do not rotate with the scene),
so the check can fail.

Object level (the paper's Fig. 1), `turned_objects`: every object of the scenes turned in place
(its points and box, about the box's vertical axis) by 0 to 90 degrees, the rest of the room
fixed; each turned box is matched to the detection of highest 3D IoU, and per angle the report
gives the detection rate (IoU >= 0.25) and the matched IoU, centre, size and yaw errors (mean and
spread over the objects). Exact C_N equivariance says nothing between the group's angles, so
this is measured, not asserted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict

from eon.geometry.group import rotate_boxes_by_element, rotate_points_by_element, rotate_points_yaw, wrap_angle
from eon.geometry.iou import box_iou_3d

TURN_ANGLES_DEG = tuple(7.5 * k for k in range(13))  # 0 to 90 degrees: one cell of C_4 and its end
DETECTED_IOU = 0.25  # a turned object counts as detected when a detection overlaps it this much
# yaw period of each symmetry code (eon.data.classes): none, 2-fold, 4-fold; round objects have no yaw
_YAW_PERIOD = {0: 2 * math.pi, 1: math.pi, 2: math.pi / 2}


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
    turned: "TurnedObjects | None" = None  # the object-level measurement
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
        if self.turned is not None:
            lines.append(self.turned.format())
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
    for k in range(1, num_rotations):
        add_rotation(report, base, detector(rotate_batch(batch, k, num_rotations)), k)
    return report


def add_rotation(report: EquivarianceReport, base, out, k: int) -> None:
    """Fold into ``report`` how far ``out``, the outputs on the scene rotated by g_k, is from
    ``base``, the outputs on the scene, moved by g_k: (seed, features_eqv) [...,C,G] rolled by k,
    (seed, index) equal, (proposal, boxes) [...,7] rotated, (proposal, objectness / class_probs)
    equal. ``base`` and ``out`` are TensorDicts or dicts with those (tuple) keys."""
    n = report.num_rotations
    feature_scale = base["seed", "features_eqv"].abs().max().clamp_min(1e-12)
    expected_features = torch.roll(base["seed", "features_eqv"], k, dims=-1)
    report.seed_feature = max(report.seed_feature, float((out["seed", "features_eqv"] - expected_features).abs().max() / feature_scale))
    report.seed_index_mismatch = max(
        report.seed_index_mismatch, float((out["seed", "index"] != base["seed", "index"]).float().mean())
    )
    expected = rotate_boxes_by_element(base["proposal", "boxes"], k, n)
    boxes = out["proposal", "boxes"]
    report.center = max(report.center, float((boxes[..., :3] - expected[..., :3]).abs().max()))
    report.size = max(report.size, float((boxes[..., 3:6] - expected[..., 3:6]).abs().max()))
    report.yaw = max(report.yaw, float(_yaw_error(boxes[..., 6], expected[..., 6]).max()))
    report.objectness = max(report.objectness, float((out["proposal", "objectness"] - base["proposal", "objectness"]).abs().max()))
    report.class_probs = max(report.class_probs, float((out["proposal", "class_probs"] - base["proposal", "class_probs"]).abs().max()))


def turn_objects(scene: TensorDict, angle: float) -> TensorDict:
    """One scene [unbatched] with every object turned by ``angle`` (radians) about its own box's
    vertical axis (its points and its box); the rest of the scene unchanged."""
    out = scene.clone()
    angle_t = torch.tensor(angle, dtype=scene["gt", "boxes"].dtype)
    for k in torch.nonzero(scene["gt", "mask"]).flatten().tolist():
        box = scene["gt", "boxes"][k]
        mine = scene["instance"] == k
        out["points"][mine] = rotate_points_yaw(scene["points"][mine] - box[:3], angle_t) + box[:3]
        out["gt", "boxes"][k, 6] = wrap_angle(box[6] + angle_t)
    return out


@dataclass
class TurnedObjects:
    """`turned_objects`' result: per angle (degrees), over ``num_objects`` turned objects, the
    detection rate and (mean, std) of the matched detection's 3D IoU, centre error (m), relative
    size error (length and width may swap) and heading error (degrees, modulo the object's
    symmetry; round objects left out)."""

    angles_deg: tuple[float, ...]
    num_objects: int
    rate: list[float]
    iou: list[tuple[float, float]]
    centre: list[tuple[float, float]]
    size: list[tuple[float, float]]
    yaw: list[tuple[float, float]]

    def format(self) -> str:
        lines = [f"objects turned in place ({self.num_objects} objects; matched detection, mean +- std):",
                 f"  {'deg':>5} {'detected':>8} {'IoU':>12} {'centre m':>12} {'size rel':>12} {'yaw deg':>12}"]
        for i, angle in enumerate(self.angles_deg):
            cells = [f"{m:.3f}+-{sd:.2f}" for m, sd in (self.iou[i], self.centre[i], self.size[i])]
            cells.append(f"{self.yaw[i][0]:.1f}+-{self.yaw[i][1]:.0f}")
            lines.append(f"  {angle:>5g} {100 * self.rate[i]:>7.1f}% " + " ".join(f"{c:>12}" for c in cells))
        return "\n".join(lines)

    def summary(self) -> str:
        """One line: the matched IoU and detection rate at 0 degrees and at the worst angle."""
        worst = min(range(len(self.angles_deg)), key=lambda i: self.iou[i][0])
        return (f"objects turned in place: matched IoU {self.iou[0][0]:.2f} at {self.angles_deg[0]:g} deg, "
                f"{self.iou[worst][0]:.2f} at {self.angles_deg[worst]:g} deg (detected {100 * self.rate[0]:.0f}% / "
                f"{100 * self.rate[worst]:.0f}%; {self.num_objects} objects)")


def _mean_std(values: list[float]) -> tuple[float, float]:
    if not values:
        return (float("nan"), float("nan"))
    t = torch.tensor(values, dtype=torch.float64)
    return (float(t.mean()), float(t.std(unbiased=False)))


@torch.no_grad()
def turned_objects(detector, batch: TensorDict, angles_deg=TURN_ANGLES_DEG, chunk: int = 8) -> TurnedObjects:
    """Turn every object of every scene of ``batch`` (collated, resampled and featurised; the
    height / intensity features are invariant to the turn) in place by each angle, detect
    (``chunk`` scenes a call), and match each turned gt box to the detection of highest 3D IoU
    (any class); see `TurnedObjects`."""
    detector.eval()
    per_angle = []
    for degrees in angles_deg:
        turned = torch.stack([turn_objects(scene, math.radians(degrees)) for scene in batch.unbind(0)])
        out = torch.cat([detector(turned[i : i + chunk].clone()) for i in range(0, turned.shape[0], chunk)])
        rows = {"iou": [], "centre": [], "size": [], "yaw": [], "hit": []}
        for b in range(turned.shape[0]):
            gt_mask = turned["gt", "mask"][b]
            gt = turned["gt", "boxes"][b][gt_mask]
            symmetry = turned["gt", "symmetry"][b][gt_mask]
            det = out["detection", "boxes"][b][out["detection", "mask"][b]]
            if len(gt) == 0:
                continue
            if len(det) == 0:
                rows["hit"] += [0.0] * len(gt)
                rows["iou"] += [0.0] * len(gt)
                continue
            iou, best = box_iou_3d(gt, det).max(dim=1)
            for k in range(len(gt)):
                truth, found = gt[k], det[best[k]]
                rows["hit"].append(float(iou[k] >= DETECTED_IOU))
                rows["iou"].append(float(iou[k]))
                if iou[k] <= 0:
                    continue
                rows["centre"].append(float((found[:3] - truth[:3]).norm()))
                straight = ((found[3:6] - truth[3:6]).abs() / truth[3:6]).mean()
                swapped = ((found[[4, 3, 5]] - truth[3:6]).abs() / truth[3:6]).mean()
                rows["size"].append(float(torch.minimum(straight, swapped)))
                period = _YAW_PERIOD.get(int(symmetry[k]))
                if period is not None:
                    error = torch.remainder(found[6] - truth[6] + period / 2, period) - period / 2
                    rows["yaw"].append(math.degrees(abs(float(error))))
        per_angle.append(rows)
    return TurnedObjects(
        angles_deg=tuple(float(a) for a in angles_deg), num_objects=len(per_angle[0]["hit"]),
        rate=[sum(r["hit"]) / max(len(r["hit"]), 1) for r in per_angle],
        iou=[_mean_std(r["iou"]) for r in per_angle], centre=[_mean_std(r["centre"]) for r in per_angle],
        size=[_mean_std(r["size"]) for r in per_angle], yaw=[_mean_std(r["yaw"]) for r in per_angle],
    )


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
           angles_deg=TURN_ANGLES_DEG) -> EquivarianceReport:
    """The full report: scene-level deviations over C_N and `turned_objects` on every object of
    the batch's scenes (at ``angles_deg``; none: not measured)."""
    report = scene_equivariance(detector, batch, num_rotations, tolerance)
    report.turned = turned_objects(detector, batch, angles_deg) if angles_deg else None
    return report


