"""Procedural streets, the sensor: analytic LiDAR ray casting over a (ring, azimuth) grid, and the
KITTI-style annotations (truncation, occlusion, difficulty) of what it saw."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from eon.data.readers.kitti import IMAGE_SHAPE, KITTI_CLASSES, KittiFrame, KittiObjects, difficulty, image_boxes, lidar_to_camera_boxes, observation_angle
from eon.data.synthetic.street.layout import StreetLayout
from eon.data.synthetic.street.objects import _QUADRIC, _QUADRIC_RADIUS, _SLAB
from eon.data.synthetic.street.rig import CALIB, OCCLUSION_THRESHOLDS, RING_ELEVATIONS_DEG, SENSOR_HEIGHT


# ---------------------------------------------------------------------------------------------
# The LiDAR: analytic ray casting over a (ring, azimuth) grid
# ---------------------------------------------------------------------------------------------


def _intersect(parts: np.ndarray, part: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Range [N] to the first hit of the ray from the origin along dirs [N,3] with parts[part]
    (inf where it misses or starts inside)."""
    p = parts[part]
    kind = p[:, 7].astype(np.int64)
    c, s = np.cos(p[:, 3]), np.sin(p[:, 3])
    half = p[:, 4:7]
    # origin and direction in the part frame scaled to unit half sizes
    o = np.stack([-c * p[:, 0] - s * p[:, 1], s * p[:, 0] - c * p[:, 1], -p[:, 2]], 1) / half
    d = np.stack([c * dirs[:, 0] + s * dirs[:, 1], c * dirs[:, 1] - s * dirs[:, 0], dirs[:, 2]], 1) / half
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-1.0 - o) / d, (1.0 - o) / d
        slab = _SLAB[kind]
        enter = np.where(slab, np.minimum(t1, t2), -np.inf).max(1)
        leave = np.where(slab, np.maximum(t1, t2), np.inf).min(1)
        q = _QUADRIC[kind]
        a, b = (q * d * d).sum(1), (q * o * d).sum(1)
        cc = (q * o * o).sum(1) - _QUADRIC_RADIUS[kind] ** 2
        disc = b * b - a * cc
        has = a > 0
        root = np.sqrt(np.where(has, disc, 0.0))
        enter = np.where(has, np.maximum(enter, (-b - root) / a), enter)
        leave = np.where(has, np.minimum(leave, (-b + root) / a), leave)
        hit = (enter <= leave) & (enter > 0) & ~(has & (disc < 0))
    return np.where(hit, enter, np.inf)


def _candidates(parts: np.ndarray, elevations: np.ndarray, az0: float, step: float, num_az: int, wrap: bool):
    """(part [N], ray [N]) pairs whose ray may hit the part: each part's conservative
    (elevation, azimuth) bounds over the ray grid (rays indexed ring * num_az + azimuth)."""
    c, s = np.cos(parts[:, 3]), np.sin(parts[:, 3])
    half = parts[:, 4:7]
    ox, oy = -c * parts[:, 0] - s * parts[:, 1], s * parts[:, 0] - c * parts[:, 1]  # sensor in part frame
    r_min = np.hypot(np.maximum(np.abs(ox) - half[:, 0], 0), np.maximum(np.abs(oy) - half[:, 1], 0))
    r_max = np.hypot(np.abs(ox) + half[:, 0], np.abs(oy) + half[:, 1])
    z_lo, z_hi = parts[:, 2] - half[:, 2], parts[:, 2] + half[:, 2]
    inside = r_min <= 1e-6
    r_min = np.maximum(r_min, 1e-6)
    e_hi = np.arctan2(z_hi, np.where(z_hi > 0, r_min, r_max))
    e_lo = np.arctan2(z_lo, np.where(z_lo < 0, r_min, r_max))
    i0, i1 = np.searchsorted(elevations, e_lo, "left"), np.searchsorted(elevations, e_hi, "right")
    sx, sy = np.array([-1, 1, 1, -1]), np.array([-1, -1, 1, 1])
    cx = parts[:, 0:1] + c[:, None] * sx * half[:, 0:1] - s[:, None] * sy * half[:, 1:2]
    cy = parts[:, 1:2] + s[:, None] * sx * half[:, 0:1] + c[:, None] * sy * half[:, 1:2]
    centre = np.arctan2(parts[:, 1], parts[:, 0])
    rel = np.remainder(np.arctan2(cy, cx) - centre[:, None] + math.pi, 2 * math.pi) - math.pi
    a_lo, a_hi = centre + rel.min(1), centre + rel.max(1)
    k0 = np.ceil((a_lo - az0) / step - 1e-9).astype(np.int64)
    k1 = np.floor((a_hi - az0) / step + 1e-9).astype(np.int64) + 1
    if wrap:
        k1 = np.minimum(k1, k0 + num_az)
        k0, k1 = np.where(inside, 0, k0), np.where(inside, num_az, k1)
    else:
        k0, k1 = np.where(inside, 0, np.clip(k0, 0, num_az)), np.where(inside, num_az, np.clip(k1, 0, num_az))
    rings, azs = np.maximum(i1 - i0, 0), np.maximum(k1 - k0, 0)
    count = rings * azs
    part = np.repeat(np.arange(len(parts)), count)
    local = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    ring = i0[part] + local // azs[part]
    az = k0[part] + local % azs[part]
    if wrap:
        az %= num_az
    return part, ring * num_az + az


@dataclass
class Scan:
    """One LiDAR sweep: points [P,3], owner [P] (object index, -1 background), intensity [P],
    blocked [K] fraction of the rays reaching object k that hit something else (or ground) first."""

    points: np.ndarray
    owner: np.ndarray
    intensity: np.ndarray
    blocked: np.ndarray


class _Sensor:
    """Ray grid and noise model of the LiDAR."""

    def __init__(self, fov_deg, azimuth_resolution_deg, max_range, noise, dropout):
        self.elevations = np.sort(np.radians(RING_ELEVATIONS_DEG))
        self.step = math.radians(azimuth_resolution_deg)
        self.wrap = fov_deg is None
        if self.wrap:
            self.num_az = int(round(2 * math.pi / self.step))
            self.az0 = -math.pi
        else:
            half = math.radians(fov_deg)
            self.num_az = int(math.floor(2 * half / self.step)) + 1
            self.az0 = -half
        az = self.az0 + np.arange(self.num_az) * self.step
        e = self.elevations[:, None]
        dirs = np.broadcast_arrays(np.cos(e) * np.cos(az), np.cos(e) * np.sin(az), np.sin(e))
        self.dirs = np.stack(dirs, -1).reshape(-1, 3)  # [rings * num_az, 3], ray = ring * num_az + azimuth
        self.max_range, self.noise, self.dropout = max_range, noise, dropout

    def scan(self, layout: StreetLayout, rng: np.random.Generator) -> Scan:
        parts, dirs, num_objects = layout.parts, self.dirs, len(layout.boxes)
        a, b = layout.slope
        down = dirs[:, 2] - a * dirs[:, 0] - b * dirs[:, 1]  # ground: z = -h + a x + b y
        with np.errstate(divide="ignore"):
            best = np.where(down < 0, -SENSOR_HEIGHT / down, np.inf)
        first = np.where(np.isfinite(best), -1, -2)  # part index; -1 ground, -2 nothing
        part, ray = _candidates(parts, self.elevations, self.az0, self.step, self.num_az, self.wrap)
        t = _intersect(parts, part, dirs[ray])
        hit = t < self.max_range
        part, ray, t = part[hit], ray[hit], t[hit]
        np.minimum.at(best, ray, t)
        won = t == best[ray]
        first[ray[won]] = part[won]

        # occlusion: rays that reach each object (any of its parts) vs. rays it is first for
        owner_of_part = parts[:, 9].astype(np.int64)
        owner = owner_of_part[part]
        obj = owner >= 0
        covered = np.bincount(np.unique(owner[obj] * len(dirs) + ray[obj]) // len(dirs), minlength=num_objects)
        first_owner = np.where(first >= 0, owner_of_part[np.maximum(first, 0)], -1)
        visible = np.bincount(first_owner[(first_owner >= 0) & (best < self.max_range)], minlength=num_objects)
        blocked = 1.0 - visible[:num_objects] / np.maximum(covered[:num_objects], 1)

        keep = (best < self.max_range) & (rng.random(len(dirs)) >= self.dropout)
        rays = np.flatnonzero(keep)
        r = best[rays] + rng.normal(0.0, self.noise, len(rays))
        points = dirs[rays] * r[:, None]
        owner = first_owner[rays]
        on_part = first[rays] >= 0
        reflect = np.where(on_part, parts[np.maximum(first[rays], 0), 8], self._ground_reflectance(layout, points))
        intensity = np.clip(reflect * rng.uniform(0.75, 1.25, len(rays)), 0.0, 1.0)
        return Scan(points, owner, intensity, blocked)

    @staticmethod
    def _ground_reflectance(layout: StreetLayout, points: np.ndarray) -> np.ndarray:
        """Asphalt, with dashed lane lines and solid edge lines painted bright."""
        c, s = math.cos(layout.road_yaw), math.sin(layout.road_yaw)
        u, v = c * points[:, 0] + s * points[:, 1], c * points[:, 1] - s * points[:, 0]
        reflect = np.full(len(points), 0.15)
        lines = np.asarray(layout.lane_lines)
        if len(lines):
            near = np.abs(v[:, None] - lines[None]).min(1) < 0.08
            dashed = np.abs(v[:, None] - lines[None, :-2]).min(1) < 0.08 if len(lines) > 2 else np.zeros(len(v), bool)
            paint = near & (~dashed | (np.remainder(u, 9.0) < 3.0))
            reflect[paint] = 0.8
        return reflect


# ---------------------------------------------------------------------------------------------
# KITTI-style annotations
# ---------------------------------------------------------------------------------------------


def _annotations(frame: str, boxes: np.ndarray, labels: np.ndarray, blocked: np.ndarray) -> KittiFrame:
    location, dims_hwl, rotation_y = lidar_to_camera_boxes(boxes, CALIB)
    bbox, truncated = image_boxes(boxes, CALIB, IMAGE_SHAPE)
    objects = KittiObjects(
        types=[KITTI_CLASSES[k] for k in labels],
        truncated=truncated,
        occluded=np.digitize(blocked, OCCLUSION_THRESHOLDS).astype(np.int64),
        alpha=observation_angle(location, rotation_y),
        bbox2d=bbox,
        dims_hwl=dims_hwl,
        location=location,
        rotation_y=rotation_y,
    )
    return KittiFrame(frame, objects, boxes, difficulty(objects), np.zeros((0, 4)))


