"""Geometry: the yaw group C_N, rotations, oriented boxes, 3D IoU, NMS and box coding."""

from eon.geometry.box_coder import BoxCoder
from eon.geometry.boxes import box_corners, points_in_boxes, points_to_box_frame, validate_boxes
from eon.geometry.group import (
    group_angles,
    group_matrices,
    group_matrices_2d,
    rotate_boxes_by_element,
    rotate_points_by_element,
    rotate_points_yaw,
    shift_group_axis,
    wrap_angle,
    yaw_matrix,
    yaw_to_bin,
)
from eon.geometry.iou import box_intersection_3d, box_iou_3d, box_iou_bev
from eon.geometry.nms import batched_nms_3d, nms_3d

__all__ = [
    "BoxCoder",
    "batched_nms_3d",
    "box_corners",
    "box_intersection_3d",
    "box_iou_3d",
    "box_iou_bev",
    "group_angles",
    "group_matrices",
    "group_matrices_2d",
    "nms_3d",
    "points_in_boxes",
    "points_to_box_frame",
    "rotate_boxes_by_element",
    "rotate_points_by_element",
    "rotate_points_yaw",
    "shift_group_axis",
    "validate_boxes",
    "wrap_angle",
    "yaw_matrix",
    "yaw_to_bin",
]
