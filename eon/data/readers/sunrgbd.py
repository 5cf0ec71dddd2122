"""SUN RGB-D in the two preprocessed layouts people already have (10 VoteNet classes).

Points are in VoteNet's upright depth frame (x right, y forward, z up), colours in [0,1].

- VoteNet (``sunrgbd_pc_bbox_votes_50k_v*_{train,val}/``): ``%06d_pc.npz`` with ``pc`` (N,6)
  and ``%06d_bbox.npy`` rows ``(cx, cy, cz, l, w, h, heading, class)`` where l, w, h are HALF
  sizes along the box x, y, z and ``heading`` turns from +x towards -y (clockwise seen from
  above, VoteNet's docstring; its box corners use ``rotz(-heading)``). So our yaw = -heading.
- mmdetection3d (v1.x info ``.pkl`` + ``points/*.bin`` float32 (N,6)): ``bbox_3d`` is already
  ``(cx, cy, cz, dx, dy, dz, yaw)`` with full sizes and yaw counter-clockwise (checked on the
  sample: the bed's box holds twice as many points with +yaw as with -yaw).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from eon.data.readers.scannet import MMDet3DInfos, instance_from_boxes
from eon.data.io.pointcloud import load_numpy
from eon.data.schema import make_scene
from eon.geometry.group import wrap_angle

SUNRGBD_CLASSES: tuple[str, ...] = (
    "bed",
    "table",
    "sofa",
    "chair",
    "toilet",
    "desk",
    "dresser",
    "night_stand",
    "bookshelf",
    "bathtub",
)


def votenet_to_boxes(rows: np.ndarray, source: str = "<bbox.npy>") -> tuple[np.ndarray, np.ndarray]:
    """VoteNet bbox rows [K,8] (half sizes, clockwise heading, class) -> (boxes [K,7], labels int64 [K])."""
    rows = np.asarray(rows, dtype=np.float64)
    if rows.ndim != 2 or rows.shape[1] != 8:
        raise ValueError(f"{source}: VoteNet boxes must have shape [K,8], got {list(rows.shape)}")
    if not np.isfinite(rows).all():
        raise ValueError(f"{source}: VoteNet boxes contain NaN/inf")
    labels = rows[:, 7]
    if (labels != np.round(labels)).any() or (labels < 0).any() or (labels >= len(SUNRGBD_CLASSES)).any():
        raise ValueError(f"{source}: class ids must be integers in [0, {len(SUNRGBD_CLASSES) - 1}], got {labels.tolist()}")
    yaw = wrap_angle(torch.from_numpy(-rows[:, 6])).numpy()
    boxes = np.concatenate([rows[:, :3], 2.0 * rows[:, 3:6], yaw[:, None]], axis=1)
    return boxes, labels.astype(np.int64)


def boxes_to_votenet(boxes: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Inverse of `votenet_to_boxes`: boxes [K,7] + labels [K] -> VoteNet rows [K,8]."""
    boxes = np.asarray(boxes, dtype=np.float64)
    heading = wrap_angle(torch.from_numpy(-boxes[:, 6])).numpy()
    return np.concatenate([boxes[:, :3], 0.5 * boxes[:, 3:6], heading[:, None], np.asarray(labels)[:, None]], axis=1)


def _scene(points: np.ndarray, boxes: np.ndarray, labels: np.ndarray, index: int, source: str):
    """Scene TensorDict from (N,>=6) points x,y,z,r,g,b (colour in [0,1]) and boxes [K,7]."""
    if points.ndim != 2 or points.shape[1] < 6:
        raise ValueError(f"{source}: points must have shape [N,6] (x,y,z,r,g,b), got {list(points.shape)}")
    xyz = torch.from_numpy(np.ascontiguousarray(points[:, :3], dtype=np.float32))
    gt = torch.from_numpy(boxes.astype(np.float32))
    return make_scene(
        xyz,
        torch.from_numpy(np.ascontiguousarray(points[:, 3:6], dtype=np.float32)),
        instance_from_boxes(xyz, gt),
        gt,
        torch.from_numpy(labels.astype(np.int64)),
        None,
        scene_index=index,
        source=source,
        num_classes=len(SUNRGBD_CLASSES),
    )


class SunRGBDVoteNet(Dataset):
    """A VoteNet SUN RGB-D folder (one split): ``%06d_pc.npz`` + ``%06d_bbox.npy`` per frame."""

    classes = SUNRGBD_CLASSES

    def __init__(self, data_dir):
        self.data_dir = Path(data_dir)
        if not self.data_dir.is_dir():
            raise ValueError(f"{self.data_dir}: SUN RGB-D folder does not exist")
        self.frames = sorted(p.name[: -len("_pc.npz")] for p in self.data_dir.glob("*_pc.npz"))

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, index: int):
        frame = self.frames[index]
        pc_file, bbox_file = self.data_dir / f"{frame}_pc.npz", self.data_dir / f"{frame}_bbox.npy"
        try:
            with load_numpy(pc_file, ".npz") as data:
                points = data["pc"]
            rows = load_numpy(bbox_file, ".npy")
        except KeyError:
            raise ValueError(f"{pc_file}: no 'pc' array") from None
        except (OSError, ValueError, EOFError) as err:
            raise ValueError(f"{pc_file} / {bbox_file}: cannot read SUN RGB-D frame ({err})") from None
        boxes, labels = votenet_to_boxes(rows.reshape(-1, 8) if rows.size == 0 else rows, str(bbox_file))
        return _scene(points, boxes, labels, index, str(pc_file))


class SunRGBDMMDet3D(MMDet3DInfos):
    """SUN RGB-D in mmdetection3d's v1.x info-pkl layout (``data_list`` of frames)."""

    classes = SUNRGBD_CLASSES
    dataset_name = "SUN RGB-D"

    def __getitem__(self, index: int):
        _, source, path, points, boxes, labels = self.read_frame(index, box_width=7)
        return _scene(points, boxes, labels, index, f"{source} ({path})")
