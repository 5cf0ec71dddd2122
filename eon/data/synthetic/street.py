"""ProceduralStreet: the embedded default outdoor dataset of procedurally generated street scenes.

Every scene is built deterministically from ``(split, seed, index)``: a road (lanes, parking
strips, an optional cross street) on a slightly sloped ground, kerbs and sidewalks, building
blocks along the road with gaps, poles, trees and bushes, and Car / Pedestrian / Cyclist objects
(`KITTI_CLASSES`, symmetry 0) made of convex parts. A 64-ring rotating LiDAR at the origin,
``SENSOR_HEIGHT`` above the ground, casts its rays analytically against the parts, so occlusion,
range-dependent density and the ring structure come out of the geometry.

Frame: the LiDAR's (x forward, y left, z up). Box ``(cx, cy, cz, dx, dy, dz, yaw)``: dx is the
length along the object's heading (a car's front, a pedestrian's face, a bicycle's front wheel
side), yaw CCW about +z. Boxes are tight and amodal (the extent of the parts); noisy returns are
clipped into their box, so every foreground point lies inside it.

Orientations (what makes EON useful outdoors): cars follow the road (parallel or anti-parallel,
a few degrees of noise; some turning at the cross street or angle-parked), cyclists follow it
with a wider spread, pedestrians face any direction.

Point feature: an intensity in [0, 1] (`point_features` [P,1], like KITTI's reflectance), from
a per-part reflectance (lane markings bright, tyres and glass dark) with random variation.

Per object, KITTI difficulty attributes are computed as the devkit would read them from a label
file: the 2D box from projecting the 3D box with a fixed KITTI-like camera (`CALIB`,
`IMAGE_SHAPE`), truncation = fraction of the box outside the image, occlusion level from the
fraction of the rays reaching the object that something else (or the ground) blocks first. They
are served by `ProceduralStreet.frame_annotations` as an `eon.data.readers.kitti.KittiFrame`, so the KITTI
evaluator runs on procedural streets unchanged.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.data import Dataset

from eon.data.readers.kitti import (
    IMAGE_SHAPE,
    KITTI_CLASSES,
    KittiCalib,
    KittiFrame,
    KittiObjects,
    difficulty,
    image_boxes,
    lidar_to_camera_boxes,
    observation_angle,
)
from eon.data.synthetic.indoor import _footprint, _inside_any, _Room
from eon.data.schema import make_scene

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

# ---------------------------------------------------------------------------------------------
# Parts: rows [cx, cy, cz, yaw, hx, hy, hz, kind, reflectance, owner] (owner -1 = background).
# Each kind is an intersection of slabs |x_i| <= h_i and a quadric over some axes, in the part's
# frame scaled by its half sizes, so one ray test serves all of them.
# ---------------------------------------------------------------------------------------------

BOX, ROUNDED, ELLIPSOID, CYLINDER_Z, CYLINDER_Y = range(5)
_SLAB = np.array([[1, 1, 1], [1, 1, 1], [0, 0, 0], [0, 0, 1], [0, 1, 0]], dtype=bool)
_QUADRIC = np.array([[0, 0, 0], [1, 1, 1], [1, 1, 1], [1, 1, 0], [1, 0, 1]], dtype=float)
_QUADRIC_RADIUS = np.array([1.0, 1.3, 1.0, 1.0, 1.0])  # ROUNDED: a box with its edges cut by an ellipsoid


class _Parts:
    """Parts of one object or of the background, each given by its axis-aligned extents."""

    def __init__(self):
        self.rows: list[list[float]] = []

    def add(self, kind: int, lo, hi, reflectance: float, yaw: float = 0.0) -> None:
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        self.rows.append([*(lo + hi) / 2, yaw, *(hi - lo) / 2, kind, reflectance, -1])

    def pillar(self, x: float, y: float, z0: float, z1: float, r: float, reflectance: float) -> None:
        """A vertical cylinder of radius ``r`` around (x, y) from z0 to z1."""
        self.add(CYLINDER_Z, (x - r, y - r, z0), (x + r, y + r, z1), reflectance)

    def array(self) -> np.ndarray:
        return np.array(self.rows, dtype=float).reshape(-1, 10)


def place_parts(parts: np.ndarray, x: float, y: float, z: float, yaw: float, owner: int = -1) -> np.ndarray:
    """parts [M,10] in a local frame -> scene frame: turned by ``yaw`` about +z, moved to (x, y, z)."""
    out = parts.copy()
    c, s = math.cos(yaw), math.sin(yaw)
    out[:, 0] = x + c * parts[:, 0] - s * parts[:, 1]
    out[:, 1] = y + s * parts[:, 0] + c * parts[:, 1]
    out[:, 2] += z
    out[:, 3] += yaw
    out[:, 9] = owner
    return out


# ---------------------------------------------------------------------------------------------
# Objects: rng -> (parts [M,10] with the origin at the bottom centre of the tight box, (L, W, H)).
# Local x is the heading.
# ---------------------------------------------------------------------------------------------


def _car(rng) -> _Parts:
    p = _Parts()
    length, width, height = rng.uniform(3.5, 4.8), rng.uniform(1.5, 1.9), rng.uniform(1.4, 1.7)
    paint, r = rng.uniform(0.15, 0.6), rng.uniform(0.29, 0.35)
    sill, belt = r * rng.uniform(0.6, 0.9), height * rng.uniform(0.5, 0.6)
    p.add(ROUNDED, (-length / 2, -width / 2, sill), (length / 2, width / 2, belt), paint)
    cabin = length * rng.uniform(0.45, 0.6)
    back = -length / 2 + length * rng.uniform(0.08, 0.2)
    half_w = width / 2 * rng.uniform(0.82, 0.92)
    p.add(ROUNDED, (back, -half_w, belt - 0.1), (back + cabin, half_w, height), rng.uniform(0.04, 0.1))
    axle = length / 2 - rng.uniform(0.7, 0.95)
    for x in (axle, -axle):
        for sy in (-1, 1):  # wheels, 2 cm inside the body's sides
            y0 = sy * (width / 2 - 0.02) - (0.2 if sy > 0 else 0.0)
            p.add(CYLINDER_Y, (x - r, y0, 0.0), (x + r, y0 + 0.2, 2 * r), rng.uniform(0.03, 0.08))
    return p


def _pedestrian(rng) -> _Parts:
    p = _Parts()
    height = rng.uniform(1.5, 1.9)
    skin, cloth = rng.uniform(0.2, 0.5), rng.uniform(0.1, 0.5)
    head = rng.uniform(0.09, 0.115)
    hip, shoulder = 0.5 * height, 0.8 * height
    depth, half_w = rng.uniform(0.1, 0.15), rng.uniform(0.15, 0.21)
    stride = rng.uniform(0.0, 0.3)  # half the distance between the feet, walking
    p.add(ELLIPSOID, (-head, -0.9 * head, height - 2.3 * head), (head, 0.9 * head, height), skin)
    p.add(ROUNDED, (-depth, -half_w, hip - 0.05), (depth, half_w, shoulder), cloth)
    for sy, sx in ((-1, 1), (1, -1)):  # legs: thigh and shin, one forward one back
        p.pillar(sx * stride / 2, sy * 0.09, hip * 0.45, hip, 0.075, cloth)
        p.pillar(sx * stride, sy * 0.09, 0.0, hip * 0.5, 0.06, cloth)
        p.pillar(-sx * stride / 2, sy * (half_w + 0.05), shoulder - 0.33 * height, shoulder, 0.045, skin)  # arms swing
    if rng.random() < 0.2:  # backpack
        p.add(BOX, (-depth - 0.15, -0.14, hip + 0.1), (-depth, 0.14, shoulder - 0.02), rng.uniform(0.1, 0.4))
    return p


def _cyclist(rng) -> _Parts:
    p = _Parts()
    r = rng.uniform(0.31, 0.35)
    base = rng.uniform(1.5, 1.9) - 2 * r  # wheelbase; the length is wheelbase + 2 r
    metal, cloth, skin = rng.uniform(0.3, 0.7), rng.uniform(0.1, 0.5), rng.uniform(0.2, 0.5)
    for x in (-base / 2, base / 2):
        p.add(CYLINDER_Y, (x - r, -0.025, 0.0), (x + r, 0.025, 2 * r), rng.uniform(0.05, 0.15))
    seat_x, seat_z = -0.2 * base, rng.uniform(0.85, 0.95)
    bar_x, bar_half = 0.38 * base, rng.uniform(0.28, 0.33)
    p.add(BOX, (seat_x, -0.02, seat_z - 0.1), (bar_x, 0.02, seat_z - 0.05), metal)  # top tube
    p.add(BOX, (seat_x - 0.02, -0.02, r), (seat_x + 0.02, 0.02, seat_z), metal)  # seat tube
    p.add(BOX, (bar_x - 0.02, -0.02, r), (bar_x + 0.02, 0.02, seat_z + 0.1), metal)  # fork and head tube
    p.add(BOX, (bar_x - 0.02, -bar_half, seat_z + 0.1), (bar_x + 0.02, bar_half, seat_z + 0.13), metal)  # handlebar
    top = rng.uniform(1.55, 1.9)
    head = rng.uniform(0.09, 0.11)
    lean = rng.uniform(0.15, 0.3)  # riders lean forward: torso and head ahead of the saddle
    shoulder = top - 2.4 * head
    p.add(ROUNDED, (seat_x - 0.08, -0.19, seat_z), (seat_x + lean + 0.08, 0.19, shoulder), cloth)
    head_x = seat_x + lean
    p.add(ELLIPSOID, (head_x - head, -0.9 * head, top - 2.2 * head), (head_x + head, 0.9 * head, top), skin)
    for sy in (-1, 1):
        p.add(CYLINDER_Z, (seat_x - 0.06, sy * 0.1 - 0.06, 0.1), (seat_x + 0.2, sy * 0.1 + 0.06, seat_z), cloth)  # legs
        p.add(BOX, (head_x, sy * 0.2 - 0.04, seat_z + 0.12), (bar_x, sy * 0.2 + 0.04, shoulder - 0.05), skin)  # arms
    return p


_BUILDERS = (_car, _pedestrian, _cyclist)


def build_object(label: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(parts [M,10] with the origin at the bottom centre of the tight box, sizes (L, W, H) [3])."""
    if label not in (CAR, PEDESTRIAN, CYCLIST):
        raise ValueError(f"ProceduralStreet: unknown class index {label}; classes are {KITTI_CLASSES}")
    parts = _BUILDERS[label](rng).array()
    lo, hi = (parts[:, :3] - parts[:, 4:7]).min(0), (parts[:, :3] + parts[:, 4:7]).max(0)
    parts[:, :3] -= [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]]
    return parts, hi - lo


# ---------------------------------------------------------------------------------------------
# The street, in the road frame (u along the main road, v to its left; the sensor is at u = v = 0)
# ---------------------------------------------------------------------------------------------


@dataclass
class StreetLayout:
    """Everything placed in one scene before scanning, in the LiDAR frame.

    parts [M,10] (see `place_parts`; owner = object index or -1), boxes [K,7] float64, labels [K],
    ground: z = -SENSOR_HEIGHT + slope[0] x + slope[1] y, road_yaw: direction of the main road,
    lane_lines: v of the painted lines in the road frame (for the intensity).
    """

    parts: np.ndarray
    boxes: np.ndarray
    labels: np.ndarray
    slope: tuple[float, float] = (0.0, 0.0)
    road_yaw: float = 0.0
    lane_lines: tuple[float, ...] = ()


class _Street:
    """A street under construction: road geometry, placed parts and objects, free space."""

    U_MIN, U_MAX = -35.0, 75.0

    def __init__(self, rng):
        self.rng = rng
        self.yaw = rng.normal(0.0, math.radians(4.0))
        self.slope = tuple(np.tan(rng.normal(0.0, math.radians(0.3), 2)))
        lanes, lane_w = int(rng.choice([2, 2, 3, 4])), rng.uniform(3.1, 3.7)
        ego_lane = int(rng.integers(0, max(1, lanes // 2)))  # right-hand traffic: ego in a right lane
        self.lane_w, self.lanes = lane_w, lanes
        self.lane_v0 = -(ego_lane + 0.5) * lane_w  # right edge of the travel lanes
        self.parking = [rng.random() < 0.6, rng.random() < 0.5]  # parking strips right, left
        self.angled = [rng.random() < 0.15, rng.random() < 0.15]
        strip = [4.8 if a else 2.2 for a in self.angled]
        self.right = self.lane_v0 - strip[0] * self.parking[0]
        self.left = self.lane_v0 + lanes * lane_w + strip[1] * self.parking[1]
        self.kerb_h = rng.uniform(0.1, 0.18)
        self.sidewalk = [rng.uniform(2.0, 5.0), rng.uniform(2.0, 5.0)]
        self.cross = None  # (u centre, width) of a cross street
        if rng.random() < 0.35:
            self.cross = (rng.uniform(12.0, 45.0), rng.uniform(7.0, 11.0))
        self.parts: list[np.ndarray] = []
        self.boxes, self.labels = [], []
        self.free = _Room(400.0, 400.0)
        self.free.add(_footprint((-3.0, -1.0), (1.5, 1.0), 0.0, 0.0, 0.0))  # the ego car

    # -- frames
    def xy(self, u, v):
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return c * u - s * v, s * u + c * v

    def ground(self, x, y):
        return -SENSOR_HEIGHT + self.slope[0] * x + self.slope[1] * y

    def in_cross(self, u, margin: float = 0.0) -> bool:
        return self.cross is not None and abs(u - self.cross[0]) < self.cross[1] / 2 + margin

    def support(self, u, v) -> float:
        """Height of the surface an object at (u, v) stands on: road or sidewalk."""
        on_sidewalk = (v < self.right or v > self.left) and not self.in_cross(u)
        return self.ground(*self.xy(u, v)) + (self.kerb_h if on_sidewalk else 0.0)

    def side_v(self, side: int, offset: float) -> float:
        """v at ``offset`` outside the kerb of side 0 (right) or 1 (left)."""
        return self.right - offset if side == 0 else self.left + offset

    # -- background
    def add(self, kind, u0, u1, v0, v1, z0, z1, reflectance, keep_out: bool = False) -> None:
        """A background part with road-frame extents; z relative to the ground under its centre.
        ``keep_out``: objects may not stand on its footprint."""
        u, v = (u0 + u1) / 2, (v0 + v1) / 2
        x, y = self.xy(u, v)
        z = self.ground(x, y)
        part = [x, y, z + (z0 + z1) / 2, self.yaw, (u1 - u0) / 2, (v1 - v0) / 2, (z1 - z0) / 2, kind, reflectance, -1]
        self.parts.append(np.array([part]))
        if keep_out:
            self.free.add(_footprint((u0 - u, v0 - v), (u1 - u, v1 - v), x, y, self.yaw))

    def segments(self, length: float) -> list[tuple[float, float]]:
        """Pieces of at most ``length`` along u, cut at the cross street."""
        spans = [(self.U_MIN, self.U_MAX)]
        if self.cross is not None:
            c, w = self.cross
            spans = [(self.U_MIN, c - w / 2), (c + w / 2, self.U_MAX)]
        out = []
        for a, b in spans:
            n = max(1, int(math.ceil((b - a) / length)))
            edges = np.linspace(a, b, n + 1)
            out += list(zip(edges[:-1], edges[1:]))
        return out

    def round_part(self, kind, u, v, r, z0, z1, reflectance, keep_out: bool = True) -> None:
        """A part of radius ``r`` around (u, v): a pole, a trunk, a bush."""
        self.add(kind, u - r, u + r, v - r, v + r, z0, z1, reflectance, keep_out)

    def background(self) -> None:
        for side in (0, 1):
            self._sidewalk(side)
            self._buildings(side)
            rng = self.rng
            u = self.U_MIN + rng.uniform(0.0, 15.0)
            while u < self.U_MAX:  # poles near the kerb
                if not self.in_cross(u, 1.0):
                    v, r, top = self.side_v(side, rng.uniform(0.4, 0.8)), rng.uniform(0.06, 0.12), rng.uniform(4.0, 9.0)
                    self.round_part(CYLINDER_Z, u, v, r, self.kerb_h - 0.2, top, rng.uniform(0.4, 0.7))
                u += rng.uniform(15.0, 35.0)
            if rng.random() < 0.6:  # a row of trees
                u = self.U_MIN + rng.uniform(0.0, 8.0)
                while u < self.U_MAX:
                    if not self.in_cross(u, 1.5):
                        self._tree(u, self.side_v(side, rng.uniform(0.8, min(1.5, self.sidewalk[side] - 0.3))))
                    u += rng.uniform(6.0, 15.0)

    def _sidewalk(self, side: int) -> None:
        """Raised sidewalk pieces (room for front gardens behind) and the kerbstones along them."""
        kerb, grey = self.side_v(side, 0.0), self.rng.uniform(0.2, 0.4)
        v0, v1 = sorted((kerb, self.side_v(side, self.sidewalk[side] + 3.0)))
        k0, k1 = sorted((kerb, self.side_v(side, 0.15)))
        for u0, u1 in self.segments(5.0):
            self.add(BOX, u0, u1, v0, v1, -0.3, self.kerb_h, grey)
            self.add(BOX, u0, u1, k0, k1, -0.3, self.kerb_h + 0.01, grey + 0.1)

    def _buildings(self, side: int) -> None:
        """Blocks along the sidewalk, with gaps and a clearing at the cross street; bushes in front gardens."""
        rng, walk = self.rng, self.sidewalk[side]
        u = self.U_MIN + rng.uniform(0.0, 8.0)
        while u < self.U_MAX:
            u0, u1 = u, min(u + rng.uniform(6.0, 30.0), self.U_MAX)
            if self.cross is not None:
                c, w = self.cross
                if u1 > c - w / 2 - 2.0 and u0 < c + w / 2 + 2.0:
                    u1 = c - w / 2 - 2.0
                    if u1 - u0 < 3.0:
                        u = c + w / 2 + 2.0
                        continue
            if rng.random() < 0.85:
                setback = rng.uniform(0.0, 3.0) if rng.random() < 0.4 else 0.0
                depth, height = rng.uniform(8.0, 15.0), rng.uniform(3.0, 18.0)
                v0, v1 = sorted((self.side_v(side, walk + setback), self.side_v(side, walk + setback + depth)))
                self.add(BOX, u0, u1, v0, v1, -0.5, height, rng.uniform(0.15, 0.5), keep_out=True)
                for _ in range(int(rng.integers(0, 3)) if setback > 1.0 else 0):
                    bu = rng.uniform(u0 + 1, max(u0 + 1.1, u1 - 1))
                    bv = self.side_v(side, walk + setback * rng.uniform(0.3, 0.7))
                    top = self.kerb_h + rng.uniform(0.6, 1.4)
                    r = min(rng.uniform(0.4, 1.0), setback / 2)
                    self.round_part(ELLIPSOID, bu, bv, r, self.kerb_h - 0.2, top, rng.uniform(0.3, 0.5))
            u = u1 + (rng.uniform(2.0, 12.0) if rng.random() < 0.4 else 0.0)

    def _tree(self, u: float, v: float) -> None:
        rng = self.rng
        r, trunk = rng.uniform(0.1, 0.22), rng.uniform(2.8, 4.0)
        bark, leaves = rng.uniform(0.2, 0.4), rng.uniform(0.3, 0.6)
        self.round_part(CYLINDER_Z, u, v, r, self.kerb_h - 0.2, trunk + 0.5, bark)
        for _ in range(int(rng.integers(1, 4))):  # a blobby crown, clear of objects (bottom above 2.4 m)
            cu, cv = u + rng.uniform(-0.8, 0.8), v + rng.uniform(-0.8, 0.8)
            rx, ry, rz = rng.uniform(1.2, 2.5), rng.uniform(1.2, 2.5), rng.uniform(0.9, 1.8)
            cz = max(trunk + rng.uniform(0.0, 1.0), 2.45 + self.kerb_h + rz)
            self.add(ELLIPSOID, cu - rx, cu + rx, cv - ry, cv + ry, cz - rz, cz + rz, leaves)

    # -- objects
    def place(self, label: int, u: float, v: float, yaw: float, margin: float = 0.3) -> bool:
        """Place a new object of ``label`` at road-frame (u, v), heading ``yaw`` relative to the road."""
        parts, size = build_object(label, self.rng)
        x, y = self.xy(u, v)
        yaw = self.yaw + yaw
        corners = _footprint(-size[:2] / 2, size[:2] / 2, x, y, yaw)
        if not self.free.fits(corners, margin):
            return False
        self.free.add(corners)
        z = self.support(u, v)
        self.parts.append(place_parts(parts, x, y, z, yaw, owner=len(self.boxes)))
        self.boxes.append([x, y, z + size[2] / 2, *size, yaw])
        self.labels.append(label)
        return True

    def objects(self) -> None:
        rng = self.rng
        lanes = self.lane_v0 + (np.arange(self.lanes) + 0.5) * self.lane_w
        for side in (0, 1):  # parked cars, mostly facing the traffic direction of their side
            if not self.parking[side]:
                continue
            v = (self.right + 1.1 if side == 0 else self.left - 1.1) if not self.angled[side] else (
                self.right + 2.4 if side == 0 else self.left - 2.4)
            u = self.U_MIN + rng.uniform(0.0, 5.0)
            while u < self.U_MAX:
                if rng.random() < 0.7 and not self.in_cross(u, 3.0):
                    if self.angled[side]:
                        yaw = rng.choice([-1.0, 1.0]) * rng.uniform(math.radians(50), math.radians(90))
                    else:
                        yaw = (0.0 if side == 0 or rng.random() < 0.2 else math.pi) + rng.normal(0.0, math.radians(3))
                    self.place(CAR, u, v + rng.normal(0.0, 0.15), yaw, margin=0.2)
                u += (3.0 if self.angled[side] else 5.5) + rng.exponential(2.0)
        for _ in range(int(rng.integers(2, 10))):  # moving cars in the lanes
            lane = int(rng.integers(self.lanes))
            yaw = (0.0 if lane < self.lanes / 2 else math.pi) + rng.normal(0.0, math.radians(2))
            self.place(CAR, rng.uniform(-30.0, 70.0), lanes[lane] + rng.normal(0.0, 0.25), yaw, margin=0.8)
        if self.cross is not None:  # traffic on and turning into the cross street
            c, w = self.cross
            for _ in range(int(rng.integers(0, 4))):
                lane = int(rng.integers(2))
                side = int(rng.integers(2))
                v = self.side_v(side, rng.uniform(3.0, 30.0))
                yaw = (1 if lane == 0 else -1) * math.pi / 2 + rng.normal(0.0, math.radians(3))
                self.place(CAR, c + (lane - 0.5) * w / 2, v, yaw, margin=0.8)
            for _ in range(int(rng.integers(0, 3))):
                yaw = rng.choice([0.0, math.pi]) + rng.choice([-1, 1]) * rng.uniform(math.radians(20), math.radians(70))
                self.place(CAR, c + rng.uniform(-w / 2, w / 2), rng.choice(lanes), yaw, margin=0.8)
        for _ in range(int(rng.integers(0, 5))):  # cyclists: along the road, wider spread than cars
            forward = rng.random() < 0.6
            if rng.random() < 0.7:
                v = (self.lane_v0 + 0.9) if forward else (self.lane_v0 + self.lanes * self.lane_w - 0.9)
            else:  # on a sidewalk
                v = self.side_v(int(rng.integers(2)), rng.uniform(0.9, 1.5))
            yaw = (0.0 if forward else math.pi) + rng.normal(0.0, math.radians(15))
            self.place(CYCLIST, rng.uniform(-20.0, 60.0), v, yaw, margin=0.5)
        for _ in range(int(rng.integers(2, 14))):  # pedestrians, facing anywhere, sometimes in groups
            if rng.random() < 0.8:
                side = int(rng.integers(2))
                u, v = rng.uniform(-20.0, 65.0), self.side_v(side, rng.uniform(0.5, self.sidewalk[side] + 1.5))
            else:  # crossing the road (near the cross street if there is one)
                u = self.cross[0] + rng.normal(0.0, 3.0) if self.cross is not None else rng.uniform(0.0, 50.0)
                v = rng.uniform(self.right + 0.5, self.left - 0.5)
            for _ in range(1 if rng.random() < 0.7 else int(rng.integers(2, 4))):
                yaw = rng.uniform(-math.pi, math.pi)
                self.place(PEDESTRIAN, u + rng.normal(0.0, 0.6), v + rng.normal(0.0, 0.4), yaw, margin=0.1)

    def layout(self) -> StreetLayout:
        edges = self.lane_v0 + np.arange(1, self.lanes) * self.lane_w
        return StreetLayout(
            parts=np.concatenate(self.parts) if self.parts else np.zeros((0, 10)),
            boxes=np.array(self.boxes, dtype=np.float64).reshape(-1, 7),
            labels=np.array(self.labels, dtype=np.int64),
            slope=self.slope,
            road_yaw=self.yaw,
            lane_lines=(*edges, self.lane_v0 + 0.2, self.lane_v0 + self.lanes * self.lane_w - 0.2),
        )


def street_layout(rng: np.random.Generator) -> StreetLayout:
    """A random street: background, then objects (placed without overlap, in free space)."""
    street = _Street(rng)
    street.background()
    street.objects()
    return street.layout()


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

    def __len__(self) -> int:
        return self.num_scenes

    def __getitem__(self, index: int):
        self._check_index(index)
        scene = self.generate(int(index))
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
