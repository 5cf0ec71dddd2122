"""Procedural streets, the objects: cars, pedestrians and cyclists as parametric parts (slabs and
quadrics) in their local frame, and placing them in the scene."""

from __future__ import annotations

import math

import numpy as np

from eon.data.readers.kitti import KITTI_CLASSES
from eon.data.synthetic.street.rig import CAR, CYCLIST, PEDESTRIAN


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


