"""Procedural rooms, part 4: `ProceduralIndoor` (scene i built deterministically from (split, seed,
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
from eon.data.synthetic.indoor.camera import KINECT_DEPTH_RANGE, KINECT_FOV_DEGREES, DepthCamera, single_view
from eon.data.synthetic.indoor.layout import _Room, _background, _compose, _place_objects, _rotation_2d, _visible
from eon.data.synthetic.indoor.shapes import _sample_surfaces

SPLITS = ("train", "val", "unusual")
VIEWS = ("full", "single")
# the full view's settings, which the single view leaves at these defaults (check_view)
_FULL_VIEW_DEFAULTS = {"room_orientation": "aligned", "room_jitter_degrees": 5.0, "noise": 0.01, "density": 450.0}


class ProceduralIndoor(Dataset):
    """Procedural indoor rooms; item i is a scene TensorDict (eon.data.schema), deterministic in
    ``(split, seed, i)``.

    split: "train" | "val" | "unusual" (object orientations unusual for the layout).
    orientation: "layout" (realistic) | "uniform" (any yaw); the "unusual" split needs "layout".
    view: "full" (ScanNet-like: the room's surfaces sampled at ``density`` samples per square metre
    with Gaussian ``noise`` std in metres; with ``occlusion``, what one point in the room sees all
    around; then turned by ``room_orientation`` / ``room_jitter_degrees``) | "single" (SUN
    RGB-D-like: one frame of a Kinect-like depth camera of ``fov_degrees`` (horizontal, vertical)
    and ``depth_range`` (near, far metres of depth), `camera.single_view`, in SUN RGB-D's upright
    depth frame: origin at the camera, z up, +y its heading, so the walls stand at the camera's yaw).
    The single view refuses occlusion=False and values other than the defaults of noise, density,
    room_orientation and room_jitter_degrees, which it does not use.
    min_object_points: objects seen with fewer points are removed. transform: applied to each scene.
    """

    def __init__(
        self,
        split: str = "train",
        num_scenes: int = 1000,
        seed: int = 0,
        orientation: str = "layout",
        occlusion: bool = True,
        noise: float = _FULL_VIEW_DEFAULTS["noise"],
        density: float = _FULL_VIEW_DEFAULTS["density"],
        min_object_points: int = 30,
        room_orientation: str = _FULL_VIEW_DEFAULTS["room_orientation"],
        room_jitter_degrees: float = _FULL_VIEW_DEFAULTS["room_jitter_degrees"],
        view: str = "full",
        fov_degrees: tuple[float, float] = KINECT_FOV_DEGREES,
        depth_range: tuple[float, float] = KINECT_DEPTH_RANGE,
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
        check_view(view, occlusion, room_orientation, room_jitter_degrees, noise, density, fov_degrees, depth_range)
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
        self.view = view
        self.fov_degrees, self.depth_range = tuple(map(float, fov_degrees)), tuple(map(float, depth_range))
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
        return self._generate(index)[0]

    def camera(self, index: int) -> DepthCamera:
        """The depth camera scene ``index`` was seen from (view="single"; generates the scene)."""
        if self.view != "single":
            raise ValueError(f"ProceduralIndoor: view={self.view!r} has no depth camera; use view='single'")
        return self._generate(int(index))[1]

    def _generate(self, index: int):
        """(scene, the DepthCamera of the single view or None)."""
        rng = self.rng(index)
        classes, groups = _compose(rng)
        side = math.sqrt(2.2 * len(classes) + 8.0)
        aspect = rng.uniform(0.7, 1.4)
        room = _Room(side * aspect, side / aspect)
        objects = _place_objects(rng, self.mode, room, classes, groups)
        height = rng.uniform(2.4, 3.0)
        background = _background(rng, room, height, int(rng.integers(3, 10)))
        shapes = [background] + [o[1] for o in objects]  # owner 0 is the background (already in the room frame)
        extents = np.array([[0.0] * 6] + [np.concatenate(o[1].extents()) for o in objects])  # [1+K,6]
        poses = np.array([[0.0, 0.0, 0.0]] + [o[3:6] for o in objects])  # x, y, yaw
        boxes = []
        for k, (cls, shape, symmetry, x, y, yaw) in enumerate(objects):
            lo, hi = extents[k + 1, :3], extents[k + 1, 3:]
            centre = _rotation_2d(yaw) @ ((lo[:2] + hi[:2]) / 2) + np.array([x, y])
            boxes.append([centre[0], centre[1], (lo[2] + hi[2]) / 2, *(hi - lo), yaw])
        boxes = np.array(boxes, dtype=np.float64).reshape(-1, 7)

        camera = None
        if self.view == "single":
            fov = tuple(math.radians(a) for a in self.fov_degrees)
            points, owner, camera = single_view(rng, room, height, shapes, poses, boxes, fov, self.depth_range,
                                                self.min_object_points)
            seen = np.ones(len(points), dtype=bool)
        else:
            points, owner, seen = self._full_view(rng, room, height, shapes, extents, poses)
        obj = owner > 0
        keep = obj.copy()  # objects occupy their boxes: drop the background inside them
        keep[~obj] = ~_inside_any(points[~obj], boxes)
        points, owner = points[keep & seen], owner[keep & seen]

        # objects hidden (almost) entirely are removed, with their points
        counts = np.bincount(owner, minlength=len(objects) + 1)[1:]
        kept = np.flatnonzero(counts >= self.min_object_points)
        new_id = np.full(len(objects) + 1, -2)
        new_id[0] = -1
        new_id[kept + 1] = np.arange(len(kept))
        instance = new_id[owner]
        points, instance = points[instance >= -1], instance[instance >= -1]

        boxes = boxes[kept]
        if camera is not None:  # into the upright depth frame: origin at the camera, its heading +y
            points -= camera.position
            boxes[:, :3] -= camera.position
            frame_yaw = camera.frame_yaw
        else:  # turn the whole room (by a uniform yaw, or a small jitter off the axes)
            jitter = math.radians(self.room_jitter_degrees)
            frame_yaw = rng.uniform(-math.pi, math.pi) if self.room_orientation == "random" else rng.uniform(-jitter, jitter)
        rot = _rotation_2d(frame_yaw)
        points[:, :2] = points[:, :2] @ rot.T
        boxes[:, :2] = boxes[:, :2] @ rot.T
        boxes[:, 6] += frame_yaw
        order = rng.permutation(len(points))  # shuffle the points
        labels = [objects[k][0] for k in kept]
        symmetry = [objects[k][2] for k in kept]
        scene = make_scene(
            torch.from_numpy(points[order]).float(),
            None,
            torch.from_numpy(instance[order]),
            torch.from_numpy(boxes).float(),
            torch.tensor(labels, dtype=torch.long),
            torch.tensor(symmetry, dtype=torch.long),
            index,
            source=f"ProceduralIndoor({self.split}, seed={self.seed})[{index}]",
        )
        return scene, camera

    def _full_view(self, rng, room: _Room, height: float, shapes: list, extents: np.ndarray, poses: np.ndarray):
        """The surfaces sampled at ``density`` with ``noise`` (an object's points clipped into its
        extents [1+K,6]), and what a camera seeing all around sees: (points [M,3] room frame,
        owner [M], seen bool [M])."""
        local, normals, owner = _sample_surfaces(rng, shapes, self.density)
        local = local + rng.normal(0.0, self.noise, local.shape) if self.noise > 0 else local
        obj = owner > 0
        # clip into the tight box, 0.1 mm inside so float32 rounding keeps points in
        local[obj] = np.clip(local[obj], extents[owner[obj], :3] + 1e-4, extents[owner[obj], 3:] - 1e-4)
        c, s = np.cos(poses[:, 2])[owner], np.sin(poses[:, 2])[owner]
        points = np.stack([c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1], local[:, 2]], 1)
        points[:, :2] += poses[owner, :2]
        if not self.occlusion:
            return points, owner, np.ones(len(points), dtype=bool)
        nx, ny = normals[:, 0], normals[:, 1]
        normals = np.stack([c * nx - s * ny, s * nx + c * ny, normals[:, 2]], 1)
        return points, owner, _visible(points, normals, self._camera(rng, room, height), 1.2)

    @staticmethod
    def _camera(rng, room: _Room, height: float) -> np.ndarray:
        """A camera position at eye height in free space (away from every footprint)."""
        for _ in range(30):
            xy = rng.uniform(-1, 1, 2) * (room.half - 0.5)
            probe = xy + np.array([[-0.4, -0.4], [0.4, -0.4], [0.4, 0.4], [-0.4, 0.4]])
            if room.fits(probe, margin=0.0):
                break
        return np.array([xy[0], xy[1], min(rng.uniform(1.3, 1.8), height - 0.2)])


def check_view(view, occlusion, room_orientation, room_jitter_degrees, noise, density,
               fov_degrees=KINECT_FOV_DEGREES, depth_range=KINECT_DEPTH_RANGE) -> None:
    """ValueError unless the settings make sense for ``view`` (the full view's settings at their
    defaults for the single view, a field of view and depth range a camera can have)."""
    if view not in VIEWS:
        raise ValueError(f"ProceduralIndoor: unknown view {view!r}; use 'full' or 'single'")
    if len(fov_degrees) != 2 or not all(0 < a < 180 for a in fov_degrees):
        raise ValueError(f"ProceduralIndoor: fov_degrees must be (horizontal, vertical) in (0, 180), got {fov_degrees}")
    if len(depth_range) != 2 or not 0 < depth_range[0] < depth_range[1]:
        raise ValueError(f"ProceduralIndoor: depth_range must be (near, far) with 0 < near < far, got {depth_range}")
    if view != "single":
        return
    if not occlusion:
        raise ValueError("ProceduralIndoor: view='single' is what one camera sees; occlusion=False has no single view")
    given = {"room_orientation": room_orientation, "room_jitter_degrees": room_jitter_degrees, "noise": noise,
             "density": density}
    changed = [f"{k}={v!r} (default {_FULL_VIEW_DEFAULTS[k]!r})" for k, v in given.items() if v != _FULL_VIEW_DEFAULTS[k]]
    if changed:
        raise ValueError(
            f"ProceduralIndoor: view='single' does not use {', '.join(changed)}: in a single view the camera's heading "
            "sets the room's yaw in the frame, the sensor's rays the point density and Kinect's depth noise the "
            "noise; leave these at their defaults")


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
