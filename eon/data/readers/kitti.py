"""KITTI object detection: velodyne scans, label_2 objects and calib, in the native layout.

Frames (KITTI devkit): lidar x forward, y left, z up; rectified camera x right, y down, z
forward, ``p_rect = R0_rect Tr_velo_to_cam p_velo``. A label gives h, w, l, the bottom-face
centre (x, y, z) and ``rotation_y`` about the camera y axis; the object's length axis in the
camera is ``(cos ry, 0, -sin ry)`` (the devkit's corners use ``R_y(ry)``).

Our lidar box: centre = the box centre (bottom centre moved up by h/2) mapped to the lidar
frame, ``(dx, dy, dz) = (l, w, h)``, yaw = heading of the length axis mapped to the lidar
frame and projected on its ground plane. With an ideal calib this is ``-ry - pi/2``; with the
real (slightly tilted) calib the inverse `lidar_to_camera_boxes` solves the same projection in
closed form, so camera -> lidar -> camera is exact up to float64 rounding.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from eon.data.readers.scannet import instance_from_boxes, read_points_bin
from eon.data.schema import make_scene

KITTI_CLASSES: tuple[str, ...] = ("Car", "Pedestrian", "Cyclist")
DIFFICULTY_NAMES: tuple[str, ...] = ("easy", "moderate", "hard")  # index; -1 = unknown
# The devkit's difficulty rules, easy/moderate/hard: an object belongs to a difficulty when its 2D
# box is TALLER than the height (strictly: a 40 px car is not easy), and its occlusion level and
# truncation are at most the maxima (evaluate_object.cpp, clean_data). One rule for the dataset's
# labels and the evaluator: `difficulty_levels`.
MIN_HEIGHT = (40.0, 25.0, 25.0)  # px
MAX_OCCLUSION = (0, 1, 2)
MAX_TRUNCATION = (0.15, 0.30, 0.50)
IMAGE_SHAPE = (375, 1242)  # (height, width) px of KITTI's left colour image


@dataclass
class KittiCalib:
    """P2 [3,4] (left colour camera projection), R0_rect [3,3], Tr_velo_to_cam [3,4], float64."""

    P2: np.ndarray
    R0_rect: np.ndarray
    Tr_velo_to_cam: np.ndarray

    @property
    def velo_to_rect(self) -> np.ndarray:
        """[4,4] lidar -> rectified camera."""
        r0, tr = np.eye(4), np.eye(4)
        r0[:3, :3], tr[:3, :] = self.R0_rect, self.Tr_velo_to_cam
        return r0 @ tr

    @property
    def rect_to_velo(self) -> np.ndarray:
        """[4,4] rectified camera -> lidar."""
        return np.linalg.inv(self.velo_to_rect)


@dataclass
class KittiObjects:
    """The objects of one label_2 file (every type, DontCare included), camera frame, float64."""

    types: list[str]
    truncated: np.ndarray  # [K]
    occluded: np.ndarray  # [K] int64, 0-3
    alpha: np.ndarray  # [K]
    bbox2d: np.ndarray  # [K,4] left, top, right, bottom (px)
    dims_hwl: np.ndarray  # [K,3] height, width, length (m)
    location: np.ndarray  # [K,3] bottom-face centre, rectified camera frame
    rotation_y: np.ndarray  # [K]


def read_velodyne(path) -> np.ndarray:
    """float32 [N,4] x, y, z, reflectance; ValueError naming the file if its size is not N*16 bytes."""
    return read_points_bin(path, 4)


_CALIB_KEYS = {"P2": ("P2",), "R0_rect": ("R0_rect", "R_rect"), "Tr_velo_to_cam": ("Tr_velo_to_cam", "Tr_velo_cam")}


def read_calib(path) -> KittiCalib:
    """Parse a KITTI ``calib/*.txt``; ValueError naming the file and the missing/bad key."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ValueError(f"{path}: cannot read KITTI calib file ({err.strerror or err})") from None
    values = {}
    for line in text.splitlines():
        key, sep, rest = line.partition(":")
        if sep:
            values[key.strip()] = rest.split()
    out = {}
    for name, aliases in _CALIB_KEYS.items():
        key = next((a for a in aliases if a in values), None)
        if key is None:
            raise ValueError(f"{path}: KITTI calib has no {name} entry")
        size = 9 if name == "R0_rect" else 12
        try:
            matrix = np.array([float(v) for v in values[key]], dtype=np.float64)
        except ValueError:
            raise ValueError(f"{path}: non-numeric value in calib entry {key}") from None
        if matrix.shape != (size,) or not np.isfinite(matrix).all():
            raise ValueError(f"{path}: calib entry {key} must be {size} finite numbers, got {len(matrix)}")
        out[name] = matrix.reshape(3, 3) if size == 9 else matrix.reshape(3, 4)
    return KittiCalib(**out)


def read_label(path) -> KittiObjects:
    """Parse a KITTI ``label_2/*.txt`` (15 fields per object, a 16th score is ignored)."""
    path = Path(path)
    try:
        lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    except OSError as err:
        raise ValueError(f"{path}: cannot read KITTI label file ({err.strerror or err})") from None
    types, numbers = [], []
    for number, line in enumerate(lines, 1):
        fields = line.split()
        if len(fields) not in (15, 16):
            raise ValueError(f"{path}:{number}: expected 15 fields per object, got {len(fields)}")
        try:
            row = [float(v) for v in fields[1:15]]
        except ValueError:
            raise ValueError(f"{path}:{number}: non-numeric field in {line!r}") from None
        if not np.isfinite(row).all():
            raise ValueError(f"{path}:{number}: NaN/inf field in {line!r}")
        types.append(fields[0])
        numbers.append(row)
    table = np.array(numbers, dtype=np.float64).reshape(-1, 14)
    return KittiObjects(
        types=types,
        truncated=table[:, 0],
        occluded=table[:, 1].astype(np.int64),
        alpha=table[:, 2],
        bbox2d=table[:, 3:7],
        dims_hwl=table[:, 7:10],
        location=table[:, 10:13],
        rotation_y=table[:, 13],
    )


def _wrap(angle: np.ndarray) -> np.ndarray:
    return np.remainder(angle + np.pi, 2 * np.pi) - np.pi


def camera_to_lidar_boxes(location, dims_hwl, rotation_y, calib: KittiCalib) -> np.ndarray:
    """KITTI camera boxes (location [K,3] bottom centre, dims [K,3] h,w,l, rotation_y [K]) -> lidar boxes [K,7]."""
    location, dims = np.asarray(location, np.float64).reshape(-1, 3), np.asarray(dims_hwl, np.float64).reshape(-1, 3)
    ry = np.asarray(rotation_y, np.float64).reshape(-1)
    h, w, l = dims[:, 0], dims[:, 1], dims[:, 2]
    to_velo = calib.rect_to_velo
    centre_rect = location - np.stack([np.zeros_like(h), h / 2, np.zeros_like(h)], axis=1)  # camera y is down
    centre = centre_rect @ to_velo[:3, :3].T + to_velo[:3, 3]
    a, b = to_velo[:3, 0], to_velo[:3, 2]  # lidar images of camera x and camera z
    heading = np.cos(ry)[:, None] * a - np.sin(ry)[:, None] * b  # the length axis in the lidar frame
    yaw = np.arctan2(heading[:, 1], heading[:, 0])
    return np.concatenate([centre, np.stack([l, w, h, _wrap(yaw)], axis=1)], axis=1)


def lidar_to_camera_boxes(boxes, calib: KittiCalib) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of `camera_to_lidar_boxes`: lidar boxes [K,7] -> (location [K,3], dims h,w,l [K,3], rotation_y [K])."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 7)
    to_rect, to_velo = calib.velo_to_rect, calib.rect_to_velo
    l, w, h, yaw = boxes[:, 3], boxes[:, 4], boxes[:, 5], boxes[:, 6]
    centre_rect = boxes[:, :3] @ to_rect[:3, :3].T + to_rect[:3, 3]
    location = centre_rect + np.stack([np.zeros_like(h), h / 2, np.zeros_like(h)], axis=1)
    # find ry with (cos ry * a - sin ry * b) parallel, on the ground plane, to u = (cos yaw, sin yaw)
    a, b = to_velo[:3, 0], to_velo[:3, 2]
    cy, sy = np.cos(yaw), np.sin(yaw)
    a_cross, b_cross = a[1] * cy - a[0] * sy, b[1] * cy - b[0] * sy
    ry = np.arctan2(a_cross, b_cross)
    along = np.cos(ry) * (a[0] * cy + a[1] * sy) - np.sin(ry) * (b[0] * cy + b[1] * sy)
    ry = np.where(along < 0, ry + np.pi, ry)
    return location, np.stack([h, w, l], axis=1), _wrap(ry)


def difficulty_levels(height, occluded, truncated) -> np.ndarray:
    """int64 [K]: the easiest difficulty (0 easy, 1 moderate, 2 hard) whose rules an object with
    2D box ``height`` [K] px, ``occluded`` [K] and ``truncated`` [K] meets, -1 for none. The rules
    loosen with the level, so an object counts at difficulty d exactly when 0 <= level <= d."""
    height, occluded, truncated = (np.asarray(v, np.float64).reshape(-1) for v in (height, occluded, truncated))
    level = np.full(len(height), -1, dtype=np.int64)
    for index in reversed(range(len(MIN_HEIGHT))):  # hardest first, easier levels overwrite
        ok = (height > MIN_HEIGHT[index]) & (occluded <= MAX_OCCLUSION[index]) & (truncated <= MAX_TRUNCATION[index])
        level[ok] = index
    return level


def difficulty(objects: KittiObjects) -> np.ndarray:
    """int64 [K]: `difficulty_levels` of a label's objects; -1 also for DontCare."""
    level = difficulty_levels(objects.bbox2d[:, 3] - objects.bbox2d[:, 1], objects.occluded, objects.truncated)
    level[np.array([t == "DontCare" for t in objects.types], dtype=bool)] = -1
    return level


def observation_angle(location, rotation_y) -> np.ndarray:
    """KITTI's alpha [K]: rotation_y - atan2(x, z) of the camera-frame ``location`` [K,3], wrapped to [-pi, pi)."""
    location = np.asarray(location, np.float64).reshape(-1, 3)
    return _wrap(np.asarray(rotation_y, np.float64) - np.arctan2(location[:, 0], location[:, 2]))


def _project(xyz: np.ndarray, calib: KittiCalib) -> np.ndarray:
    """Lidar points [...,3] -> homogeneous P2 image coordinates (u*w, v*w, w) [...,3]."""
    rect = xyz @ calib.velo_to_rect[:3, :3].T + calib.velo_to_rect[:3, 3]
    return rect @ calib.P2[:, :3].T + calib.P2[:, 3]


def fov_mask(points: np.ndarray, calib: KittiCalib, image_shape=IMAGE_SHAPE) -> np.ndarray:
    """bool [N]: lidar points [N,>=3] in front of the camera that project inside the P2 image (H, W)."""
    uvw = _project(points[:, :3].astype(np.float64), calib)
    depth = uvw[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = uvw[:, 0] / depth, uvw[:, 1] / depth
    height, width = image_shape
    return (depth > 0) & (u >= 0) & (u < width) & (v >= 0) & (v < height)


def image_boxes(boxes: np.ndarray, calib: KittiCalib, image_shape=IMAGE_SHAPE, grid: int = 5):
    """(bbox2d [K,4] (left, top, right, bottom) px, truncation [K]) of lidar boxes [K,7].

    The 2D box bounds the projection of the part of the box in front of the camera, clipped to
    the image ([0,0,0,0] if none of it is visible); truncation is the fraction of a ``grid``^3
    lattice over the box (corners included) that falls outside the image or behind the camera.
    """
    boxes = np.asarray(boxes, np.float64).reshape(-1, 7)
    s = np.linspace(-0.5, 0.5, grid)
    lattice = np.stack(np.meshgrid(s, s, s, indexing="ij"), -1).reshape(-1, 3)
    local = lattice[None] * boxes[:, None, 3:6]  # [K,G,3]
    c, sn = np.cos(boxes[:, 6:7]), np.sin(boxes[:, 6:7])
    xyz = np.stack([c * local[..., 0] - sn * local[..., 1], sn * local[..., 0] + c * local[..., 1], local[..., 2]], -1)
    uvw = _project(xyz + boxes[:, None, :3], calib)
    front = uvw[..., 2] > 0.1
    depth = np.where(front, uvw[..., 2], 1.0)
    u, v = uvw[..., 0] / depth, uvw[..., 1] / depth
    height, width = image_shape
    inside = front & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    truncation = 1.0 - inside.mean(1)
    big = np.inf
    left = np.where(front, u, big).min(1).clip(0, width - 1)
    top = np.where(front, v, big).min(1).clip(0, height - 1)
    right = np.where(front, u, -big).max(1).clip(0, width - 1)
    bottom = np.where(front, v, -big).max(1).clip(0, height - 1)
    bbox = np.stack([left, top, right, bottom], 1)
    empty = ~inside.any(1)
    bbox[empty] = 0.0
    return bbox, truncation


@dataclass
class KittiFrame:
    """Everything of one frame: raw objects, their lidar boxes and difficulty, DontCare regions."""

    frame: str
    objects: KittiObjects
    lidar_boxes: np.ndarray  # [K,7] for every object (DontCare rows are meaningless)
    difficulty: np.ndarray  # [K]
    dontcare_bbox2d: np.ndarray  # [D,4] ignore regions in the image


class KittiDataset(Dataset):
    """KITTI ``<root>/<split>/{velodyne,label_2,calib}`` -> scenes in the lidar frame.

    Item: a scene (eon.data.schema) with ``point_features`` = reflectance [P,1] and gt = the
    Car / Pedestrian / Cyclist objects (labels in `KITTI_CLASSES` order, symmetry 0). Other
    types (Van, Person_sitting, Misc, ...) and DontCare regions are in `frame_annotations`, for
    the evaluation's ignore rules. ``frames``: ids to use (default: every velodyne file).
    ``fov_crop``: keep only points that project into the camera image of size ``image_shape``.
    """

    classes = KITTI_CLASSES

    def __init__(self, root, split: str = "training", frames=None, fov_crop: bool = False, image_shape=IMAGE_SHAPE):
        self.dir = Path(root) / split
        if not (self.dir / "velodyne").is_dir():
            raise ValueError(f"{self.dir / 'velodyne'}: KITTI velodyne folder does not exist")
        self.frames = list(frames) if frames is not None else sorted(p.stem for p in (self.dir / "velodyne").glob("*.bin"))
        self.fov_crop, self.image_shape = fov_crop, tuple(image_shape)

    def __len__(self) -> int:
        return len(self.frames)

    def calib(self, index: int) -> KittiCalib:
        return read_calib(self.dir / "calib" / f"{self.frames[index]}.txt")

    def frame_annotations(self, index: int, calib: KittiCalib | None = None) -> KittiFrame:
        frame = self.frames[index]
        label_file = self.dir / "label_2" / f"{frame}.txt"
        objects = read_label(label_file) if label_file.exists() else read_label_empty()
        calib = calib if calib is not None else self.calib(index)
        cared = np.array([t != "DontCare" for t in objects.types], dtype=bool)
        return KittiFrame(
            frame=frame,
            objects=objects,
            lidar_boxes=camera_to_lidar_boxes(objects.location, objects.dims_hwl, objects.rotation_y, calib),
            difficulty=difficulty(objects),
            dontcare_bbox2d=objects.bbox2d[~cared],
        )

    def __getitem__(self, index: int):
        frame = self.frames[index]
        calib = self.calib(index)
        velodyne = self.dir / "velodyne" / f"{frame}.bin"
        points = read_velodyne(velodyne)
        if self.fov_crop:
            points = points[fov_mask(points, calib, self.image_shape)]
        annotations = self.frame_annotations(index, calib)
        keep = [i for i, t in enumerate(annotations.objects.types) if t in KITTI_CLASSES]
        boxes = torch.from_numpy(annotations.lidar_boxes[keep].astype(np.float32))
        labels = torch.tensor([KITTI_CLASSES.index(annotations.objects.types[i]) for i in keep], dtype=torch.long)
        xyz = torch.from_numpy(np.ascontiguousarray(points[:, :3]))
        return make_scene(
            xyz,
            torch.from_numpy(np.ascontiguousarray(points[:, 3:4])),
            instance_from_boxes(xyz, boxes),
            boxes,
            labels,
            None,
            scene_index=index,
            source=str(velodyne),
            num_classes=len(KITTI_CLASSES),
        )


def read_label_empty() -> KittiObjects:
    """No objects (a testing frame without label_2)."""
    z = np.zeros((0,))
    return KittiObjects([], z, z.astype(np.int64), z, np.zeros((0, 4)), np.zeros((0, 3)), np.zeros((0, 3)), z)
