"""Procedural streets, the dataset: `ProceduralStreet`, scene i built deterministically from
(split, seed, i), with its KITTI frame annotations."""

from __future__ import annotations

import zlib

import numpy as np
import torch
from torch.utils.data import Dataset

from eon.data.readers.kitti import KITTI_CLASSES, KittiCalib, KittiFrame
from eon.data.schema import make_scene
from eon.data.synthetic.indoor.dataset import _inside_any
from eon.data.synthetic.street.layout import StreetLayout, street_layout
from eon.data.synthetic.street.rig import CALIB, SPLITS
from eon.data.synthetic.street.sensor import Scan, _Sensor, _annotations


# ---------------------------------------------------------------------------------------------
# The dataset
# ---------------------------------------------------------------------------------------------


class ProceduralStreet(Dataset):
    """Procedural street scenes seen by a 64-ring LiDAR; item i is a scene TensorDict
    (eon.data.schema, classes `KITTI_CLASSES`, ``point_features`` = intensity [P,1]),
    deterministic in ``(split, seed, i)``.

    fov_deg: cast only the rays within +-fov_deg of the x axis (the front camera's view, the usual
    KITTI crop); None scans all around. azimuth_resolution_deg: horizontal ray spacing.
    noise: range noise std (m). dropout: fraction of returns lost. max_range: metres.
    min_object_points: objects with fewer returns are removed (with their points).
    cache: keep each generated scene (before ``transform``) in memory, so later epochs skip the
    ray casting (about 0.2 s a scene, as long as a training step's model work at 4096 points;
    ~0.5 MB a scene).
    """

    classes = KITTI_CLASSES

    def __init__(
        self,
        split: str = "train",
        num_scenes: int = 1000,
        seed: int = 0,
        transform=None,
        fov_deg: float | None = 45.0,
        azimuth_resolution_deg: float = 0.25,
        noise: float = 0.02,
        dropout: float = 0.1,
        max_range: float = 80.0,
        min_object_points: int = 5,
        cache: bool = True,
    ):
        if split not in SPLITS:
            raise ValueError(f"ProceduralStreet: unknown split {split!r}; choose one of {SPLITS}")
        if fov_deg is not None and not 0 < fov_deg <= 180:
            raise ValueError(f"ProceduralStreet: fov_deg must be in (0, 180] or None, got {fov_deg}")
        if not 0.01 <= azimuth_resolution_deg <= 5:
            raise ValueError(
                f"ProceduralStreet: azimuth_resolution_deg must be in [0.01, 5], got {azimuth_resolution_deg}"
            )
        numbers = {"num_scenes": num_scenes, "noise": noise, "min_object_points": min_object_points}
        if any(not np.isfinite(x) or x < 0 for x in numbers.values()) or not 0 <= dropout < 1 or not max_range > 0:
            raise ValueError(
                f"ProceduralStreet: need num_scenes, noise, min_object_points >= 0, 0 <= dropout < 1, "
                f"max_range > 0 (got {numbers}, dropout={dropout}, max_range={max_range})"
            )
        self.split, self.num_scenes, self.seed = split, int(num_scenes), int(seed)
        self.transform = transform
        self.min_object_points = int(min_object_points)
        self.sensor = _Sensor(fov_deg, azimuth_resolution_deg, float(max_range), float(noise), float(dropout))
        self._annotations: dict[int, KittiFrame] = {}
        self._scenes: dict[int, object] | None = {} if cache else None

    def __len__(self) -> int:
        return self.num_scenes

    def __getitem__(self, index: int):
        self._check_index(index)
        index = int(index)
        if self._scenes is None:
            scene = self.generate(index)
        else:
            if index not in self._scenes:
                self._scenes[index] = self.generate(index)
            scene = self._scenes[index].clone()  # transforms must not change the kept scene
        return self.transform(scene) if self.transform is not None else scene

    def _check_index(self, index: int) -> None:
        if not 0 <= index < self.num_scenes:
            raise IndexError(f"ProceduralStreet: index {index} out of range for {self.num_scenes} scenes")

    def rng(self, index: int) -> np.random.Generator:
        """The scene's generator, seeded with a hash of (split, seed, index)."""
        return np.random.default_rng([zlib.crc32(self.split.encode()), self.seed, index, 7])

    def layout(self, index: int) -> StreetLayout:
        """The scene's street before scanning (every object placed, seen or not)."""
        return street_layout(self.rng(index))

    def calib(self, index: int = 0) -> KittiCalib:
        """The (fixed) camera calibration of every scene, for `eon.eval.kitti.write_label_2`."""
        return CALIB

    def scan(self, layout: StreetLayout, rng: np.random.Generator) -> Scan:
        """This dataset's LiDAR sweep of ``layout``."""
        return self.sensor.scan(layout, rng)

    def generate(self, index: int):
        rng = self.rng(index)
        layout = street_layout(rng)
        scan = self.scan(layout, rng)
        boxes = layout.boxes.astype(np.float32).astype(np.float64)

        # objects seen by (almost) no ray are removed, with their points
        counts = np.bincount(scan.owner[scan.owner >= 0], minlength=len(boxes))
        kept = np.flatnonzero(counts >= max(self.min_object_points, 1))
        new_id = np.full(len(boxes) + 1, -2)
        new_id[-1] = -1  # background (owner -1 indexes the last slot)
        new_id[kept] = np.arange(len(kept))
        instance = new_id[scan.owner]
        keep = instance >= -1
        points, instance, intensity = scan.points[keep], instance[keep], scan.intensity[keep]
        boxes, labels, blocked = boxes[kept], layout.labels[kept], scan.blocked[kept]

        # clip foreground returns into their box (range noise can push them out), 0.1 mm inside
        fg = instance >= 0
        b = boxes[instance[fg]]
        c, s = np.cos(b[:, 6]), np.sin(b[:, 6])
        d = points[fg] - b[:, :3]
        local = np.stack([c * d[:, 0] + s * d[:, 1], c * d[:, 1] - s * d[:, 0], d[:, 2]], 1)
        local = np.clip(local, -b[:, 3:6] / 2 + 1e-4, b[:, 3:6] / 2 - 1e-4)
        back = np.stack([c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1], local[:, 2]], 1)
        points[fg] = b[:, :3] + back
        background = np.flatnonzero(~fg)  # objects occupy their boxes: no background inside them
        drop = background[_inside_any(points[background], boxes)]
        keep = np.ones(len(points), dtype=bool)
        keep[drop] = False
        points, instance, intensity = points[keep], instance[keep], intensity[keep]

        source = f"ProceduralStreet({self.split}, seed={self.seed})[{index}]"
        scene = make_scene(
            torch.from_numpy(points).float(),
            torch.from_numpy(intensity[:, None]).float(),
            torch.from_numpy(instance),
            torch.from_numpy(boxes).float(),
            torch.from_numpy(labels),
            None,
            index,
            source=source,
            num_classes=len(KITTI_CLASSES),
        )
        # annotate the boxes exactly as the scene holds them (float32, yaw wrapped)
        lidar_boxes = scene["gt", "boxes"].double().numpy()
        self._annotations[index] = _annotations(f"{self.split}-{self.seed}-{index:06d}", lidar_boxes, labels, blocked)
        return scene

    def frame_annotations(self, index: int, calib: KittiCalib | None = None) -> KittiFrame:
        """KITTI-style annotations of scene ``index`` (types, 2D boxes, truncation, occlusion,
        camera boxes, difficulty) in the structure of `eon.data.readers.kitti.KittiDataset`'s; its
        ``lidar_boxes`` are the scene's gt boxes, in order. ``calib`` is accepted for
        interface compatibility; every scene uses `CALIB`."""
        self._check_index(index)
        if index not in self._annotations:
            self.generate(index)
        return self._annotations[index]
