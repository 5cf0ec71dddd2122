"""Procedural rooms, part 1: surface primitives sampled at a density, and the parametric object
builders of the ten Scan2CAD classes (each in its local frame, front facing +x)."""

from __future__ import annotations

import math

import numpy as np

from eon.data.classes import SYMMETRY_FOUR_FOLD, SYMMETRY_INFINITE, SYMMETRY_NONE, SYMMETRY_TWO_FOLD


CHAIR, TABLE, CABINET, TRASH_BIN, BOOKSHELF, DISPLAY, SOFA, BATHTUB, BED, OTHERS = range(10)

# ---------------------------------------------------------------------------------------------
# Surface primitives, in an object's local frame:
#   box rows      [lo(3), hi(3), face mask(6: -x +x -y +y -z +z), inward(1)]  axis-aligned faces
#   cylinder rows [cx, cy, z0, z1, r]   open side surface, two-sided
#   disk rows     [cx, cy, z, r]        horizontal, facing up
# ---------------------------------------------------------------------------------------------

# For each face: which corner of the box is its origin, its two edge axes, and its normal.
_FACE_ORIGIN = np.array([[0, 0, 0], [1, 0, 0], [0, 0, 0], [0, 1, 0], [0, 0, 0], [0, 0, 1]], float)
_FACE_U = np.array([[0, 1, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1], [1, 0, 0], [1, 0, 0]], float)
_FACE_V = np.array([[0, 0, 1], [0, 0, 1], [1, 0, 0], [1, 0, 0], [0, 1, 0], [0, 1, 0]], float)
_FACE_NORMAL = np.array([[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1]], float)
_FACE_INDEX = {"x": 0, "X": 1, "y": 2, "Y": 3, "z": 4, "Z": 5}


class _Shape:
    """The surface primitives of one object (or of the background)."""

    def __init__(self):
        self.boxes: list[list[float]] = []
        self.cylinders: list[list[float]] = []
        self.disks: list[list[float]] = []

    def box(self, lo, hi, faces: str = "xXyYzZ", inward: bool = False) -> None:
        """Faces of the axis-aligned box [lo, hi]; ``faces`` names the ones to keep (x = -x side,
        X = +x side, ...); ``inward`` turns the normals inside (the cavity of an open box)."""
        mask = [0.0] * 6
        for f in faces:
            mask[_FACE_INDEX[f]] = 1.0
        self.boxes.append([*lo, *hi, *mask, float(inward)])

    def cylinder(self, cx, cy, z0, z1, r) -> None:
        self.cylinders.append([cx, cy, z0, z1, r])

    def disk(self, cx, cy, z, r) -> None:
        self.disks.append([cx, cy, z, r])

    def extents(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) [3] of the whole geometry: the tight amodal box in the local frame."""
        lows, highs = [], []
        if self.boxes:
            b = np.asarray(self.boxes)
            lows.append(b[:, 0:3].min(0))
            highs.append(b[:, 3:6].max(0))
        for cx, cy, z0, z1, r in self.cylinders:
            lows.append(np.array([cx - r, cy - r, z0]))
            highs.append(np.array([cx + r, cy + r, z1]))
        for cx, cy, z, r in self.disks:
            lows.append(np.array([cx - r, cy - r, z]))
            highs.append(np.array([cx + r, cy + r, z]))
        return np.min(lows, 0), np.max(highs, 0)


def _box_faces(shape: _Shape) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The kept faces of the shape's boxes as parallelograms (origin + s u + t v, s, t in [0, 1]):
    (origin, u, v, outward normal), each [F,3] in the local frame."""
    b = np.asarray(shape.boxes).reshape(-1, 13)
    lo, size = b[:, None, 0:3], b[:, None, 3:6] - b[:, None, 0:3]  # [B,1,3]
    keep = b[:, 6:12] > 0  # [B,6]
    origin = (lo + _FACE_ORIGIN * size)[keep]
    u, v = (_FACE_U * size)[keep], (_FACE_V * size)[keep]
    sign = np.where(b[:, 12:13] > 0, -1.0, 1.0)[:, :, None]  # inward boxes flip normals
    normal = (_FACE_NORMAL * sign)[keep]
    return origin, u, v, normal


def _sample_surfaces(rng: np.random.Generator, shapes: list[_Shape], density: float):
    """Area-proportional samples of every shape: (points [M,3] local, normals [M,3], owner [M]).

    A zero normal marks a two-sided surface (never back-face culled).
    """
    points, normals, owners = [], [], []
    for owner, shape in enumerate(shapes):
        if shape.boxes:
            origin, u, v, normal = _box_faces(shape)
            area = np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1)
            face = np.repeat(np.arange(len(area)), rng.poisson(density * area))
            st = rng.random((len(face), 2))
            points.append(origin[face] + st[:, :1] * u[face] + st[:, 1:] * v[face])
            normals.append(normal[face])
            owners.append(np.full(len(face), owner))
        if shape.cylinders:
            c = np.asarray(shape.cylinders)
            area = 2 * math.pi * c[:, 4] * (c[:, 3] - c[:, 2])
            k = np.repeat(np.arange(len(c)), rng.poisson(density * area))
            theta = rng.random(len(k)) * 2 * math.pi
            z = c[k, 2] + rng.random(len(k)) * (c[k, 3] - c[k, 2])
            r = c[k, 4]
            points.append(np.stack([c[k, 0] + r * np.cos(theta), c[k, 1] + r * np.sin(theta), z], 1))
            normals.append(np.zeros((len(k), 3)))
            owners.append(np.full(len(k), owner))
        if shape.disks:
            d = np.asarray(shape.disks)
            k = np.repeat(np.arange(len(d)), rng.poisson(density * math.pi * d[:, 3] ** 2))
            theta = rng.random(len(k)) * 2 * math.pi
            r = d[k, 3] * np.sqrt(rng.random(len(k)))
            points.append(np.stack([d[k, 0] + r * np.cos(theta), d[k, 1] + r * np.sin(theta), d[k, 2]], 1))
            normals.append(np.tile([0.0, 0.0, 1.0], (len(k), 1)))
            owners.append(np.full(len(k), owner))
    return np.concatenate(points), np.concatenate(normals), np.concatenate(owners)


# ---------------------------------------------------------------------------------------------
# Object builders: rng -> (shape in the local frame, symmetry code). Front faces +x.
# ---------------------------------------------------------------------------------------------


def _legs(s: _Shape, hx: float, hy: float, height: float, thick: float) -> None:
    """Four square legs with outer corners at (+-hx, +-hy), from the floor to ``height``."""
    for sx in (-1, 1):
        for sy in (-1, 1):
            x0, y0 = sx * hx - (thick if sx > 0 else 0), sy * hy - (thick if sy > 0 else 0)
            s.box((x0, y0, 0), (x0 + thick, y0 + thick, height), "xXyY")


def _chair(rng):
    s = _Shape()
    hx, hy = rng.uniform(0.2, 0.28), rng.uniform(0.2, 0.28)
    seat_z, seat_t = rng.uniform(0.4, 0.5), rng.uniform(0.04, 0.08)
    back_h, back_t = rng.uniform(0.35, 0.55), rng.uniform(0.03, 0.07)
    s.box((-hx, -hy, seat_z - seat_t), (hx, hy, seat_z))
    s.box((-hx, -hy, seat_z), (-hx + back_t, hy, seat_z + back_h))  # back at the rear (-x)
    _legs(s, hx, hy, seat_z - seat_t, rng.uniform(0.03, 0.05))
    if rng.random() < 0.3:  # armrests
        arm_z = seat_z + rng.uniform(0.18, 0.25)
        for sy in (-1, 1):
            y0 = sy * hy - (0.05 if sy > 0 else 0)
            s.box((-hx, y0, arm_z - 0.03), (hx * 0.8, y0 + 0.05, arm_z))
    return s, SYMMETRY_NONE


def _table(rng):
    s = _Shape()
    if rng.random() < 0.3:  # square tables are four-fold symmetric
        hx = hy = rng.uniform(0.35, 0.6)
        symmetry = SYMMETRY_FOUR_FOLD
    else:
        hx, hy = rng.uniform(0.45, 1.0), rng.uniform(0.3, 0.5)
        hy = min(hy, 0.8 * hx)  # the long side is local x
        symmetry = SYMMETRY_TWO_FOLD
    height, top_t = rng.uniform(0.68, 0.78), rng.uniform(0.03, 0.06)
    s.box((-hx, -hy, height - top_t), (hx, hy, height))
    inset = rng.uniform(0.0, 0.1)
    _legs(s, hx - inset, hy - inset, height - top_t, rng.uniform(0.04, 0.08))
    return s, symmetry


def _cabinet(rng):
    s = _Shape()
    depth, hy = rng.uniform(0.35, 0.6), rng.uniform(0.2, 0.8)
    height = rng.uniform(0.5, 0.9) if rng.random() < 0.5 else rng.uniform(1.2, 2.0)
    x0, x1 = -depth / 2, depth / 2 - 0.03  # front panel of doors set 3 cm into the box
    s.box((x0, -hy, 0), (x1, hy, height), "xyYZ")
    doors = 2 if hy > 0.3 else 1
    seam = 0.01
    edges = np.linspace(-hy, hy, doors + 1)
    for k in range(doors):  # doors (with seams between them, recessed) and handles
        s.box((x1, edges[k] + seam / 2, 0.02), (x1 + 0.02, edges[k + 1] - seam / 2, height - 0.02), "XyYZ")
        handle_y = edges[k + 1] - 0.06 if k == 0 else edges[k] + 0.04
        hz = min(height * 0.6, 1.0)
        s.box((x1 + 0.02, handle_y, hz - 0.06), (x1 + 0.03, handle_y + 0.02, hz + 0.06), "XyYzZ")
    for e in edges[1:-1]:  # the recess visible through a seam between doors
        s.box((x1 - 0.01, e - seam / 2, 0.02), (x1, e + seam / 2, height - 0.02), "X")
    return s, SYMMETRY_NONE


def _trash_bin(rng):
    s = _Shape()
    r, height = rng.uniform(0.12, 0.22), rng.uniform(0.3, 0.7)
    s.cylinder(0.0, 0.0, 0.0, height, r)
    s.disk(0.0, 0.0, 0.02, r * 0.95)
    return s, SYMMETRY_INFINITE


def _bookshelf(rng):
    s = _Shape()
    depth, hy, height = rng.uniform(0.25, 0.45), rng.uniform(0.3, 0.8), rng.uniform(0.8, 2.2)
    t = rng.uniform(0.02, 0.04)
    x0, x1 = -depth / 2, depth / 2
    s.box((x0, -hy, 0), (x1, -hy + t, height))  # side panels
    s.box((x0, hy - t, 0), (x1, hy, height))
    s.box((x0, -hy, 0), (x0 + t, hy, height), "xXZ")  # back panel
    num_boards = max(2, int(round(height / rng.uniform(0.3, 0.4)))) + 1
    for z in np.linspace(0, height - t, num_boards):  # bottom, shelves, top
        s.box((x0 + t, -hy + t, z), (x1, hy - t, z + t), "XzZ")
    return s, SYMMETRY_NONE


def _display(rng):
    s = _Shape()
    hy = rng.uniform(0.2, 0.6)
    panel_h, panel_t = hy * 2 * rng.uniform(0.55, 0.65), rng.uniform(0.02, 0.05)
    base_d, lift = rng.uniform(0.15, 0.25), rng.uniform(0.05, 0.15)
    x1 = base_d / 2  # the screen is the front face, at the front of the box
    s.box((x1 - panel_t, -hy, lift), (x1, hy, lift + panel_h))
    back_z = (lift + panel_h * 0.2, lift + panel_h * 0.7)  # housing behind the panel
    s.box((x1 - panel_t - 0.04, -hy * 0.3, back_z[0]), (x1 - panel_t, hy * 0.3, back_z[1]), "xyYzZ")
    s.box((-base_d / 2 + 0.02, -0.03, 0.01), (-base_d / 2 + 0.05, 0.03, lift + panel_h * 0.5), "xXyY")  # neck
    s.box((-base_d / 2, -min(hy, 0.15), 0), (base_d / 2, min(hy, 0.15), 0.015), "xXyYZ")  # base
    return s, SYMMETRY_NONE


def _sofa(rng):
    s = _Shape()
    depth, hy = rng.uniform(0.8, 1.0), rng.uniform(0.7, 1.2)
    seat_z, back_z = rng.uniform(0.38, 0.45), rng.uniform(0.75, 0.95)
    back_t, arm_w, arm_z = rng.uniform(0.15, 0.25), rng.uniform(0.1, 0.25), rng.uniform(0.55, 0.68)
    x0, x1 = -depth / 2, depth / 2
    s.box((x0 + back_t, -hy + arm_w, 0), (x1, hy - arm_w, seat_z), "XZ")  # seat
    s.box((x0, -hy, 0), (x0 + back_t, hy, back_z), "xXZ")  # back
    for sy in (-1, 1):  # arms
        y0 = -hy if sy < 0 else hy - arm_w
        s.box((x0 + back_t, y0, 0), (x1, y0 + arm_w, arm_z), "XyYZ")
    return s, SYMMETRY_NONE


def _bathtub(rng):
    s = _Shape()
    hx, hy, height = rng.uniform(0.35, 0.43), rng.uniform(0.7, 0.9), rng.uniform(0.45, 0.6)
    rim, floor_t = rng.uniform(0.05, 0.1), rng.uniform(0.05, 0.1)
    s.box((-hx, -hy, 0), (hx, hy, height), "xXyY")  # outside walls
    s.box((-hx + rim, -hy + rim, floor_t), (hx - rim, hy - rim, height), "xXyYz", inward=True)  # cavity
    for lo, hi in (  # the rim, four strips around the opening
        ((-hx, -hy, height), (hx, -hy + rim, height)),
        ((-hx, hy - rim, height), (hx, hy, height)),
        ((-hx, -hy + rim, height), (-hx + rim, hy - rim, height)),
        ((hx - rim, -hy + rim, height), (hx, hy - rim, height)),
    ):
        s.box(lo, hi, "Z")
    return s, SYMMETRY_TWO_FOLD


def _bed(rng):
    s = _Shape()
    hx, hy = rng.uniform(0.95, 1.1), rng.uniform(0.45, 1.0)
    base_z, head_z, head_t = rng.uniform(0.35, 0.6), rng.uniform(0.8, 1.2), rng.uniform(0.05, 0.1)
    s.box((-hx + head_t, -hy, 0), (hx, hy, base_z), "XyYZ")  # base + mattress, foot at +x
    s.box((-hx, -hy, 0), (-hx + head_t, hy, head_z), "xXyYZ")  # headboard at the rear
    edges = np.linspace(-hy + 0.05, hy - 0.05, (1 if hy < 0.6 else 2) + 1)
    for y0, y1 in zip(edges[:-1], edges[1:]):  # pillows at the head end
        s.box((-hx + head_t + 0.05, y0 + 0.03, base_z), (-hx + head_t + 0.4, y1 - 0.03, base_z + 0.12), "xXyYZ")
    return s, SYMMETRY_NONE


def _others(rng):
    """A random compound: a lamp (pole + shade), a stack of boxes or a pedestal with a top."""
    s = _Shape()
    kind = rng.integers(3)
    if kind == 0:
        height, r = rng.uniform(0.8, 1.7), rng.uniform(0.12, 0.25)
        s.disk(0.0, 0.0, 0.02, r)
        s.cylinder(0.0, 0.0, 0.0, height - 0.2, 0.015)
        s.cylinder(0.0, 0.0, height - 0.25, height, r)
    elif kind == 1:
        z = 0.0
        hx, hy = rng.uniform(0.15, 0.4), rng.uniform(0.15, 0.4)
        for _ in range(rng.integers(1, 4)):
            h = rng.uniform(0.15, 0.5)
            ox = rng.uniform(-0.3, 0.3) * hx
            s.box((ox - hx, -hy, z), (ox + hx, hy, z + h), "xXyYZ")
            z += h
            hx, hy = hx * rng.uniform(0.6, 1.0), hy * rng.uniform(0.6, 1.0)
    else:
        h, w = rng.uniform(0.5, 1.1), rng.uniform(0.05, 0.12)
        s.box((-w, -w, 0), (w, w, h), "xXyY")
        top = rng.uniform(0.2, 0.4)
        s.box((-top, -top * rng.uniform(0.5, 1.0), h), (top * 0.6, top, h + 0.04))
    return s, SYMMETRY_NONE


_BUILDERS = (_chair, _table, _cabinet, _trash_bin, _bookshelf, _display, _sofa, _bathtub, _bed, _others)
_WALL_CLASSES = (CABINET, BOOKSHELF, DISPLAY, SOFA, BATHTUB, BED)
# classes drawn for the objects that are not part of a table group, and their weights
_FREE_CLASSES = np.array([CHAIR, CABINET, TRASH_BIN, BOOKSHELF, DISPLAY, SOFA, BATHTUB, BED, OTHERS])
_FREE_WEIGHTS = np.array([1.0, 1.2, 1.0, 1.2, 1.2, 0.7, 0.5, 0.6, 1.0])
_FREE_WEIGHTS = _FREE_WEIGHTS / _FREE_WEIGHTS.sum()


