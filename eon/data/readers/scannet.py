"""ScanNetV2 files: mesh PLY vertices, scan axis alignment, and the 18-class mmdet3d layout.

- `read_axis_alignment`: the 4x4 ``axisAlignment`` of a ScanNet ``scene*.txt`` meta file.
- `ScanNetMMDet3D`: the VoteNet/mmdetection3d 18-class benchmark (``points/*.bin`` float32
  (N,6) x,y,z,r,g,b in raw scan coordinates + an info ``.pkl`` with axis-aligned boxes
  [cx,cy,cz,dx,dy,dz] in the axis-aligned frame and the ``axis_align_matrix``). Scenes are in
  the axis-aligned frame, boxes have yaw 0.
- `MMDet3DInfos`: the frames of an mmdet3d v1.x info ``.pkl`` (shared with `SunRGBDMMDet3D`).
- `instance_from_boxes`: per-point instance ids from boxes (shared by every real reader).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset


from eon.data.io.safe_pickle import load_pickle
from eon.data.schema import make_scene
from eon.geometry.boxes import points_in_boxes

# mmdetection3d / VoteNet label order of the 18-class ScanNet detection benchmark
SCANNET18_CLASSES: tuple[str, ...] = (
    "cabinet",
    "bed",
    "chair",
    "sofa",
    "table",
    "door",
    "window",
    "bookshelf",
    "picture",
    "counter",
    "desk",
    "curtain",
    "refrigerator",
    "shower_curtain",
    "toilet",
    "sink",
    "bathtub",
    "garbage_bin",
)

def read_axis_alignment(path) -> np.ndarray | None:
    """float64 [4,4] ``axisAlignment`` of a ScanNet ``scene*.txt`` meta file, None if it has none."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ValueError(f"{path}: cannot read ScanNet meta file ({err.strerror or err})") from None
    for line in text.splitlines():
        key, _, value = line.partition("=")
        if key.strip() == "axisAlignment":
            try:
                matrix = np.array([float(v) for v in value.split()], dtype=np.float64)
            except ValueError:
                raise ValueError(f"{path}: non-numeric axisAlignment {value.strip()!r}") from None
            if matrix.shape != (16,) or not np.isfinite(matrix).all():
                raise ValueError(f"{path}: axisAlignment must be 16 finite numbers, got {value.strip()!r}")
            return matrix.reshape(4, 4)
    return None


def transform_points(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 rigid transform to points [N,3] (computed in float64, returns points' dtype)."""
    out = points.astype(np.float64) @ matrix[:3, :3].T + matrix[:3, 3]
    return out.astype(points.dtype)


def instance_from_boxes(points, boxes, chunk: int = 65536) -> torch.Tensor:
    """long [P]: index of the box containing each point, -1 for none.

    A point inside several boxes goes to the smallest one (by volume), the more specific object.
    Points are tested ``chunk`` at a time, so memory stays bounded for clouds of millions of points.
    """
    points, boxes = torch.as_tensor(points, dtype=torch.float32), torch.as_tensor(boxes, dtype=torch.float32)
    instance = torch.full((points.shape[0],), -1, dtype=torch.long)
    if boxes.shape[0] == 0:
        return instance
    volume = boxes[:, 3:6].prod(-1)
    for start in range(0, points.shape[0], chunk):
        inside = points_in_boxes(points[start : start + chunk], boxes)  # [chunk,K]
        cost = torch.where(inside, volume.expand_as(inside), torch.full_like(inside, float("inf"), dtype=volume.dtype))
        best = cost.argmin(-1)
        instance[start : start + chunk] = torch.where(inside.any(-1), best, torch.full_like(best, -1))
    return instance


def read_points_bin(path, num_features: int) -> np.ndarray:
    """float32 [N, num_features] from a raw ``.bin`` point file; ValueError naming the file if malformed."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise ValueError(f"{path}: cannot read point file ({err.strerror or err})") from None
    record = 4 * num_features
    if len(raw) == 0 or len(raw) % record:
        raise ValueError(
            f"{path}: size {len(raw)} bytes is not a positive multiple of the {record}-byte record "
            f"({num_features} float32 per point); truncated or wrong layout"
        )
    points = np.frombuffer(raw, dtype=np.float32).reshape(-1, num_features)
    if not np.isfinite(points).all():
        raise ValueError(f"{path}: point file contains NaN/inf values")
    return points


def resolve_info_path(data_root: Path, relative: str) -> Path:
    """mmdet3d info paths are relative to the data root or its ``points/`` folder."""
    for candidate in (data_root / relative, data_root / "points" / relative):
        if candidate.exists():
            return candidate
    return data_root / relative


class MMDet3DInfos(Dataset):
    """The frames (``data_list``) of an mmdetection3d v1.x info ``.pkl``; ``data_root`` (where the
    point files are) defaults to the folder holding ``info_file``. Subclasses make the scenes."""

    dataset_name = "mmdet3d"  # named in error messages

    def __init__(self, info_file, data_root=None):
        self.info_file = Path(info_file)
        self.data_root = Path(data_root) if data_root is not None else self.info_file.parent
        infos = load_pickle(self.info_file)
        data_list = infos.get("data_list") if isinstance(infos, dict) else infos
        if not isinstance(data_list, list):
            raise ValueError(f"{self.info_file}: expected a dict with a 'data_list' list (mmdet3d v1.x layout)")
        self.infos = data_list

    def __len__(self) -> int:
        return len(self.infos)

    def read_frame(self, index: int, box_width: int):
        """(info dict, source str, point file Path, points float32 [N,F], boxes float64 [K,box_width],
        labels int64 [K]) of frame ``index``; ValueError naming the info file and frame if malformed."""
        info, source = self.infos[index], f"{self.info_file}[{index}]"
        try:
            lidar = info["lidar_points"]
            path = resolve_info_path(self.data_root, lidar["lidar_path"])
            num_features = int(lidar.get("num_pts_feats", 6))
            instances = info.get("instances", [])
            boxes = np.array([inst["bbox_3d"] for inst in instances], dtype=np.float64).reshape(-1, box_width)
            labels = np.array([inst["bbox_label_3d"] for inst in instances], dtype=np.int64)
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"{source}: malformed mmdet3d {self.dataset_name} info ({type(err).__name__}: {err})") from None
        return info, source, path, read_points_bin(path, num_features), boxes, labels


class ScanNetMMDet3D(MMDet3DInfos):
    """The 18-class ScanNet benchmark in mmdetection3d's info-pkl layout.

    Item: a scene (eon.data.schema) in the axis-aligned frame, ``point_features`` = RGB in [0,1]
    [P,3], gt boxes with yaw 0, labels in `SCANNET18_CLASSES` order, symmetry 0.
    ``data_root`` defaults to the folder holding ``info_file``.
    """

    classes = SCANNET18_CLASSES
    dataset_name = "ScanNet"

    def __getitem__(self, index: int):
        info, source, path, raw, boxes, labels = self.read_frame(index, box_width=6)
        try:
            align = np.asarray(info.get("axis_align_matrix", np.eye(4)), dtype=np.float64)
        except (TypeError, ValueError):
            align = None
        if align is None or align.shape != (4, 4) or not np.isfinite(align).all():
            raise ValueError(f"{source}: axis_align_matrix must be a finite 4x4 matrix")
        points = transform_points(align, raw[:, :3])
        colors = raw[:, 3:6] / 255.0 if raw.shape[1] >= 6 else np.zeros((len(raw), 0), np.float32)
        gt = np.concatenate([boxes, np.zeros((len(boxes), 1))], axis=1).astype(np.float32)
        points_t = torch.from_numpy(points)
        return make_scene(
            points_t,
            torch.from_numpy(colors.astype(np.float32)),
            instance_from_boxes(points_t, gt),
            gt,
            labels,
            None,
            scene_index=index,
            source=f"{source} ({path})",
            num_classes=len(SCANNET18_CLASSES),
        )
