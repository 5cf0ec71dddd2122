"""Procedural rooms, part 3: `ProceduralIndoor` (scene i built deterministically from (split, seed,
i)) and `RoomFileCache` (the rooms generated once and kept in a folder)."""

from __future__ import annotations

import hashlib
import json
import math
import os
import warnings
import zlib
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from torch.utils.data import Dataset

from eon.data.classes import SCAN2CAD_CLASSES
from eon.data.schema import make_scene
from eon.data.synthetic.indoor.layout import _Room, _background, _compose, _place_objects, _rotation_2d, _visible
from eon.data.synthetic.indoor.shapes import _sample_surfaces

SPLITS = ("train", "val", "unusual")


class ProceduralIndoor(Dataset):
    """Procedural indoor rooms; item i is a scene TensorDict (eon.data.schema), deterministic in
    ``(split, seed, i)``.

    split: "train" | "val" | "unusual" (object orientations unusual for the layout).
    orientation: "layout" (realistic) | "uniform" (any yaw); the "unusual" split needs "layout".
    occlusion: single-view occlusion from a virtual camera in the room. noise: sensor noise
    std in metres. density: surface samples per square metre. transform: applied to each scene.
    """

    def __init__(
        self,
        split: str = "train",
        num_scenes: int = 1000,
        seed: int = 0,
        orientation: str = "layout",
        occlusion: bool = True,
        noise: float = 0.01,
        density: float = 450.0,
        min_object_points: int = 30,
        room_orientation: str = "aligned",
        room_jitter_degrees: float = 5.0,
        transform=None,
    ):
        if split not in SPLITS:
            raise ValueError(f"ProceduralIndoor: unknown split {split!r}; choose one of {SPLITS}")
        if orientation not in ("layout", "uniform"):
            raise ValueError(f"ProceduralIndoor: unknown orientation {orientation!r}; use 'layout' or 'uniform'")
        if split == "unusual" and orientation != "layout":
            raise ValueError(
                "ProceduralIndoor: the 'unusual' split defines its own orientations; use orientation='layout'"
            )
        if room_orientation not in ("aligned", "random"):
            raise ValueError(
                f"ProceduralIndoor: unknown room_orientation {room_orientation!r}; use 'aligned' or 'random'"
            )
        if not 0.0 <= room_jitter_degrees <= 180.0:
            raise ValueError(f"ProceduralIndoor: room_jitter_degrees must be in [0, 180], got {room_jitter_degrees}")
        if num_scenes < 0 or noise < 0 or density <= 0:
            raise ValueError(
                f"ProceduralIndoor: need num_scenes >= 0, noise >= 0, density > 0 "
                f"(got {num_scenes}, {noise}, {density})"
            )
        self.split, self.num_scenes, self.seed = split, int(num_scenes), int(seed)
        self.mode = "unusual" if split == "unusual" else orientation
        self.occlusion, self.noise, self.density = occlusion, float(noise), float(density)
        self.min_object_points = int(min_object_points)
        self.room_orientation, self.room_jitter_degrees = room_orientation, float(room_jitter_degrees)
        self.transform = transform
        self.classes = SCAN2CAD_CLASSES

    def __len__(self) -> int:
        return self.num_scenes

    def __getitem__(self, index: int):
        if not 0 <= index < self.num_scenes:
            raise IndexError(f"ProceduralIndoor: index {index} out of range for {self.num_scenes} scenes")
        scene = self.generate(int(index))
        return self.transform(scene) if self.transform is not None else scene

    def rng(self, index: int) -> np.random.Generator:
        """The scene's generator, seeded with a hash of (split, seed, index)."""
        return np.random.default_rng([zlib.crc32(self.split.encode()), self.seed, index])

    def generate(self, index: int):
        rng = self.rng(index)
        classes, groups = _compose(rng)
        side = math.sqrt(2.2 * len(classes) + 8.0)
        aspect = rng.uniform(0.7, 1.4)
        room = _Room(side * aspect, side / aspect)
        objects = _place_objects(rng, self.mode, room, classes, groups)
        height = rng.uniform(2.4, 3.0)
        background = _background(rng, room, height, int(rng.integers(3, 10)))

        # sample everything in local frames; owner 0 is the background (already in the room frame)
        shapes = [background] + [o[1] for o in objects]
        local, normals, owner = _sample_surfaces(rng, shapes, self.density)
        extents = np.array([[0.0] * 6] + [np.concatenate(o[1].extents()) for o in objects])  # [1+K,6]
        poses = np.array([[0.0, 0.0, 0.0]] + [o[3:6] for o in objects])  # x, y, yaw
        local = local + rng.normal(0.0, self.noise, local.shape) if self.noise > 0 else local
        obj = owner > 0
        # clip into the tight box, 0.1 mm inside so float32 rounding keeps points in
        local[obj] = np.clip(local[obj], extents[owner[obj], :3] + 1e-4, extents[owner[obj], 3:] - 1e-4)
        c, s = np.cos(poses[:, 2])[owner], np.sin(poses[:, 2])[owner]
        points = np.stack([c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1], local[:, 2]], 1)
        points[:, :2] += poses[owner, :2]
        nx, ny = normals[:, 0], normals[:, 1]
        normals = np.stack([c * nx - s * ny, s * nx + c * ny, normals[:, 2]], 1)

        boxes = []
        for k, (cls, shape, symmetry, x, y, yaw) in enumerate(objects):
            lo, hi = extents[k + 1, :3], extents[k + 1, 3:]
            centre = _rotation_2d(yaw) @ ((lo[:2] + hi[:2]) / 2) + np.array([x, y])
            boxes.append([centre[0], centre[1], (lo[2] + hi[2]) / 2, *(hi - lo), yaw])
        boxes = np.array(boxes, dtype=np.float64).reshape(-1, 7)
        keep = obj.copy()  # objects occupy their boxes: drop the background inside them
        keep[~obj] = ~_inside_any(points[~obj], boxes)
        if self.occlusion:
            keep &= _visible(points, normals, self._camera(rng, room, height), 1.2)
        points, owner = points[keep], owner[keep]

        # objects hidden (almost) entirely are removed, with their points
        counts = np.bincount(owner, minlength=len(objects) + 1)[1:]
        kept = np.flatnonzero(counts >= self.min_object_points)
        new_id = np.full(len(objects) + 1, -2)
        new_id[0] = -1
        new_id[kept + 1] = np.arange(len(kept))
        instance = new_id[owner]
        points, instance = points[instance >= -1], instance[instance >= -1]

        # turn the whole room (by a uniform yaw, or a small jitter off the axes), shuffle the points
        jitter = math.radians(self.room_jitter_degrees)
        room_yaw = rng.uniform(-math.pi, math.pi) if self.room_orientation == "random" else rng.uniform(-jitter, jitter)
        rot = _rotation_2d(room_yaw)
        points[:, :2] = points[:, :2] @ rot.T
        boxes = boxes[kept]
        boxes[:, :2] = boxes[:, :2] @ rot.T
        boxes[:, 6] += room_yaw
        order = rng.permutation(len(points))
        labels = [objects[k][0] for k in kept]
        symmetry = [objects[k][2] for k in kept]
        return make_scene(
            torch.from_numpy(points[order]).float(),
            None,
            torch.from_numpy(instance[order]),
            torch.from_numpy(boxes).float(),
            torch.tensor(labels, dtype=torch.long),
            torch.tensor(symmetry, dtype=torch.long),
            index,
            source=f"ProceduralIndoor({self.split}, seed={self.seed})[{index}]",
        )

    @staticmethod
    def _camera(rng, room: _Room, height: float) -> np.ndarray:
        """A camera position at eye height in free space (away from every footprint)."""
        for _ in range(30):
            xy = rng.uniform(-1, 1, 2) * (room.half - 0.5)
            probe = xy + np.array([[-0.4, -0.4], [0.4, -0.4], [0.4, 0.4], [-0.4, 0.4]])
            if room.fits(probe, margin=0.0):
                break
        return np.array([xy[0], xy[1], min(rng.uniform(1.3, 1.8), height - 0.2)])


def _inside_any(points: np.ndarray, boxes: np.ndarray, cell: float = 0.1) -> np.ndarray:
    """bool [M]: the point is inside at least one box [K,7] (room frame, float64)."""
    inside = np.zeros(len(points), dtype=bool)
    if len(points) == 0 or len(boxes) == 0:
        return inside
    # cheap prefilter: a bird's-eye grid marking the cells under each box's bounding rectangle
    origin = points[:, :2].min(0)
    ij = ((points[:, :2] - origin) / cell).astype(np.int64)
    grid = np.zeros(ij.max(0) + 2, dtype=bool)
    reach = 0.5 * np.abs(boxes[:, 3:5]).sum(1)  # half the footprint's diagonal bound
    for (cx, cy), r in zip(boxes[:, :2], reach):
        i0, j0 = np.maximum(((np.array([cx, cy]) - r - origin) / cell).astype(np.int64), 0)
        i1, j1 = ((np.array([cx, cy]) + r - origin) / cell).astype(np.int64) + 1
        grid[i0:i1, j0:j1] = True
    candidates = np.flatnonzero(grid[ij[:, 0], ij[:, 1]])
    d = points[candidates, None, :] - boxes[None, :, :3]  # [C,K,3]
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    lx, ly = c * d[..., 0] + s * d[..., 1], c * d[..., 1] - s * d[..., 0]
    half = boxes[:, 3:6] / 2
    within = (np.abs(lx) <= half[:, 0]) & (np.abs(ly) <= half[:, 1]) & (np.abs(d[..., 2]) <= half[:, 2])
    inside[candidates] = within.any(1)
    return inside


class RoomFileCache(Dataset):
    """The rooms of a `ProceduralIndoor`, generated once and kept in ``folder``.

    ``<folder>/<split>-<key>.pt`` holds every room of the split (before any transform); the key
    hashes the generator's settings and its source (every module of this package), so a change of either generates
    anew. The first run writes the file (atomically), later runs read it; an unreadable file is
    generated anew with a warning. The rooms stay in memory, as ``cache: true`` keeps them.
    """

    def __init__(self, rooms: ProceduralIndoor, folder: str | Path):
        if rooms.transform is not None:
            raise ValueError("RoomFileCache keeps untransformed rooms: give it a ProceduralIndoor without transform")
        self.classes = rooms.classes
        settings = {k: v for k, v in vars(rooms).items() if k not in ("transform", "classes")}
        digest = hashlib.sha1(json.dumps(settings, sort_keys=True).encode())
        for source in sorted(Path(__file__).parent.glob("*.py")):
            digest.update(source.read_bytes())
        self.path = Path(folder) / f"{rooms.split}-{digest.hexdigest()[:16]}.pt"
        self.rooms = self._read() if self.path.exists() else None
        if self.rooms is None:
            self.rooms = [rooms[i] for i in range(len(rooms))]
            self.path.parent.mkdir(parents=True, exist_ok=True)
            partial = self.path.with_name(f".{self.path.name}.{os.getpid()}")
            torch.save([room.to_dict() for room in self.rooms], partial)
            os.replace(partial, self.path)

    def _read(self) -> list | None:
        try:
            return [TensorDict(room, batch_size=[]) for room in torch.load(self.path, weights_only=True)]
        except Exception as error:  # noqa: BLE001 - any unreadable file is generated anew
            warnings.warn(f"{self.path}: unreadable room cache ({error}); generating the rooms anew", stacklevel=3)
            return None

    def __len__(self) -> int:
        return len(self.rooms)

    def __getitem__(self, index: int):
        return self.rooms[index]
