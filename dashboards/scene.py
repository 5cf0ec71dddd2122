"""Rerun logging of one scene: a point cloud and ground-truth / predicted boxes, coloured by class.

Entity layout under ``entity`` (e.g. ``scene`` or ``scene/<run>/<rank>``)::

    <entity>             AnnotationContext: class id -> name + colour (static)
    <entity>/points      Points3D (RGB colours, or grey)
    <entity>/gt          Boxes3D, class ids and names: thin white wireframes next to predictions,
                         in class colours with their names when drawn alone
    <entity>/pred        Boxes3D in class colours, "name score" labels

Boxes are ``(cx, cy, cz, dx, dy, dz, yaw)`` in the z-up scene frame (DESIGN.md). Every function
takes the ``rr.RecordingStream`` to write to (no global recording).
"""

from __future__ import annotations

import colorsys
from collections.abc import Sequence

import numpy as np
import rerun as rr

POINT_GREY = (110, 110, 110)
TRUTH_COLOR = (235, 235, 235)  # ground truth next to predictions: white, thin
TRUTH_LINE, PRED_LINE = 1.0, 2.5  # box line widths, UI points


def class_colors(num_classes: int) -> np.ndarray:
    """uint8 [C,3]: distinct, fixed colours (hues evenly spaced, alternating brightness)."""
    colors = [
        colorsys.hsv_to_rgb(i / max(num_classes, 1), 0.75, 0.95 if i % 2 == 0 else 0.75) for i in range(num_classes)
    ]
    return (np.array(colors, dtype=np.float64).reshape(-1, 3) * 255).round().astype(np.uint8)


def class_annotation_context(class_names: Sequence[str]) -> rr.AnnotationContext:
    """AnnotationContext giving class id i the name ``class_names[i]`` and a colour of `class_colors`."""
    colors = class_colors(len(class_names))
    return rr.AnnotationContext(
        [rr.AnnotationInfo(id=i, label=name, color=tuple(int(c) for c in colors[i])) for i, name in enumerate(class_names)]
    )


def boxes3d(boxes, labels, class_names: Sequence[str], scores=None, **style) -> rr.Boxes3D:
    """rr.Boxes3D of boxes [K,7] in class colours (faces lightly filled), labelled with the class
    names of ``labels`` [K] (and ``scores`` [K]: "name score"); ``style``: rr.Boxes3D fields to
    set or override (colors, radii, fill_mode, ...)."""
    boxes = np.asarray(boxes, dtype=np.float32).reshape(-1, 7)
    labels = np.asarray(labels, dtype=np.int64).reshape(-1)
    names = [class_names[i] if 0 <= i < len(class_names) else str(i) for i in labels]
    if scores is not None:
        names = [f"{name} {score:.2f}" for name, score in zip(names, np.asarray(scores).reshape(-1))]
    return rr.Boxes3D(
        centers=boxes[:, :3],
        half_sizes=0.5 * boxes[:, 3:6],
        rotation_axis_angles=[rr.RotationAxisAngle(axis=[0.0, 0.0, 1.0], radians=float(y)) for y in boxes[:, 6]],
        class_ids=labels,
        labels=names,
        **({"radii": rr.Radius.ui_points(PRED_LINE), "fill_mode": "TransparentFillMajorWireframe"} | style),
    )


def truth_boxes3d(boxes, labels, class_names: Sequence[str]) -> rr.Boxes3D:
    """Ground truth to compare predictions with: thin white wireframes, class names only on hover."""
    return boxes3d(boxes, labels, class_names, colors=TRUTH_COLOR, radii=rr.Radius.ui_points(TRUTH_LINE),
                   fill_mode="MajorWireframe", show_labels=False)


def log_scene(
    rec: rr.RecordingStream,
    entity: str,
    points,
    class_names: Sequence[str],
    gt_boxes=None,
    gt_labels=None,
    pred_boxes=None,
    pred_labels=None,
    pred_scores=None,
    point_colors=None,
    step: int | None = None,
) -> None:
    """Log points [P,3] (``point_colors`` [P,3] in [0,1] or uint8), gt and predicted boxes (with
    predictions, even none, the gt is drawn as `truth_boxes3d`).

    ``step`` sets the "step" timeline (the monitor logs a probe scene per training step).
    """
    rec.log(entity, class_annotation_context(class_names), static=True)
    if step is not None:
        rec.set_time("step", sequence=step)
    points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    if point_colors is None:
        colors = np.broadcast_to(np.array(POINT_GREY, dtype=np.uint8), points.shape)
    else:
        colors = np.asarray(point_colors)
        if colors.dtype.kind == "f":
            colors = (np.clip(colors, 0.0, 1.0) * 255).round().astype(np.uint8)
    rec.log(f"{entity}/points", rr.Points3D(points, colors=colors[:, :3], radii=rr.Radius.ui_points(1.5)))
    if gt_boxes is not None:
        style = boxes3d if pred_boxes is None else truth_boxes3d
        rec.log(f"{entity}/gt", style(gt_boxes, gt_labels, class_names))
    if pred_boxes is not None:
        rec.log(f"{entity}/pred", boxes3d(pred_boxes, pred_labels, class_names, pred_scores))


def overview_eye(points) -> tuple[np.ndarray, np.ndarray]:
    """A camera (position, look_target) seeing the whole scene of ``points`` [P,3] at an angle from
    above, from the -y side (z up)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    low, high = points.min(axis=0), points.max(axis=0)
    target = (low + high) / 2
    extent = float(np.linalg.norm(high - low))
    return target + extent * np.array([-0.2, -0.62, 0.62]), target
