"""Geometry: the yaw group C_N, rotations, oriented boxes, 3D IoU, NMS and box coding."""
