"""Procedural streets, the rig: splits, class ids, the LiDAR's height and rings, the KITTI-like
camera calibration and the occlusion-level thresholds."""

from __future__ import annotations

import numpy as np

from eon.data.readers.kitti import KittiCalib


SPLITS = ("train", "val")
CAR, PEDESTRIAN, CYCLIST = range(3)
SENSOR_HEIGHT = 1.73
# HDL-64E-like rings: upper block +2 .. -8.33 deg, lower block -8.83 .. -24.8 deg
RING_ELEVATIONS_DEG = np.concatenate([np.linspace(2.0, -8.33, 32), np.linspace(-8.83, -24.8, 32)])
# An ideal KITTI-like rig: the camera 0.27 m ahead of and 0.08 m below the LiDAR, KITTI's P2 intrinsics.
CALIB = KittiCalib(
    P2=np.array(
        [[721.5377, 0.0, 609.5593, 44.85728], [0.0, 721.5377, 172.854, 0.2163791], [0.0, 0.0, 1.0, 0.002745884]]
    ),
    R0_rect=np.eye(3),
    Tr_velo_to_cam=np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, -0.08], [1.0, 0.0, 0.0, -0.27]]),
)
# blocked fraction of an object's rays: below 0.15 -> level 0, below 0.5 -> 1, else 2
OCCLUSION_THRESHOLDS = (0.15, 0.5)

