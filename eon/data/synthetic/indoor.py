"""ProceduralIndoor: the embedded default dataset of procedurally generated indoor rooms.

Every scene is built deterministically from ``(split, seed, index)``: a room (floor, walls with
gaps or missing, clutter as background) with 4-12 objects of the ten Scan2CAD classes, each made
of parametric parts (chair = seat + back + legs, bookshelf = open-front frame with shelves, ...),
sampled on their surfaces at a fixed density, with Gaussian sensor noise and single-view occlusion.

Object frame: origin on the floor under the object, z up, the object's FRONT (chair seat front,
display screen, shelf opening, bed foot) faces local +x; the box yaw rotates local x into the
scene. Boxes are tight and amodal: the extent of the object's geometry before occlusion; noisy
points are clipped into them, so every foreground point lies inside its box.

Orientation modes: "layout" (chairs face their table, wall objects stand against a wall facing
into the room), "uniform" (any yaw), and the "unusual" split (chairs turned away from tables,
wall objects turned to the wall or sideways).

Room orientation: "aligned" (default) keeps the walls on the axes up to a small uniform jitter
(``room_jitter_degrees``), as ScanNet scans are roughly axis-aligned, so layout objects take yaws
near multiples of 90 degrees; "random" turns the whole room by a uniform yaw, so box yaws take
every value (this rewards scene-level equivariance).
"""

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

from eon.data.classes import (
    SCAN2CAD_CLASSES,
    SYMMETRY_FOUR_FOLD,
    SYMMETRY_INFINITE,
    SYMMETRY_NONE,
    SYMMETRY_TWO_FOLD,
)
from eon.data.schema import make_scene

SPLITS = ("train", "val", "unusual")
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


def _sample_surfaces(rng: np.random.Generator, shapes: list[_Shape], density: float):
    """Area-proportional samples of every shape: (points [M,3] local, normals [M,3], owner [M]).

    A zero normal marks a two-sided surface (never back-face culled).
    """
    points, normals, owners = [], [], []
    for owner, shape in enumerate(shapes):
        if shape.boxes:
            b = np.asarray(shape.boxes)
            lo, size = b[:, None, 0:3], b[:, None, 3:6] - b[:, None, 0:3]  # [B,1,3]
            keep = b[:, 6:12] > 0  # [B,6]
            origin = (lo + _FACE_ORIGIN * size)[keep]
            u, v = (_FACE_U * size)[keep], (_FACE_V * size)[keep]
            sign = np.where(b[:, 12:13] > 0, -1.0, 1.0)[:, :, None]  # inward boxes flip normals
            normal = (_FACE_NORMAL * sign)[keep]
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


# ---------------------------------------------------------------------------------------------
# Placement in the room frame (room centred at the origin, walls at x = +-W/2, y = +-L/2)
# ---------------------------------------------------------------------------------------------


def _rotation_2d(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


def _footprint(lo, hi, x: float, y: float, yaw: float) -> np.ndarray:
    """[4,2] bird's-eye corners of the local extents [lo, hi] placed at (x, y) with ``yaw``."""
    corners = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    return corners @ _rotation_2d(yaw).T + np.array([x, y])


def _overlap(a: np.ndarray, b: np.ndarray, margin: float) -> bool:
    """Separating-axis test of two convex quadrilaterals [4,2] (True if closer than ``margin``)."""
    edges = np.concatenate([a[[1, 2]] - a[[0, 1]], b[[1, 2]] - b[[0, 1]]])  # 2 edge directions each
    axes = np.stack([-edges[:, 1], edges[:, 0]], 1)
    axes /= np.linalg.norm(axes, axis=1, keepdims=True) + 1e-12
    pa, pb = a @ axes.T, b @ axes.T  # [4, 4 axes]
    separated = (pa.max(0) + margin < pb.min(0)) | (pb.max(0) + margin < pa.min(0))
    return not separated.any()


class _Room:
    """Free-space bookkeeping: the room's half sizes and the footprints placed so far."""

    def __init__(self, width: float, length: float):
        self.half = np.array([width / 2, length / 2])
        self.footprints: list[np.ndarray] = []
        self._circles = np.zeros((0, 3))  # bounding circle (x, y, r) of every footprint

    def add(self, corners: np.ndarray) -> None:
        self.footprints.append(corners)
        centre = corners.mean(0)
        radius = np.linalg.norm(corners - centre, axis=1).max()
        self._circles = np.concatenate([self._circles, [[*centre, radius]]])

    def fits(self, corners: np.ndarray, margin: float = 0.05) -> bool:
        if (np.abs(corners) > self.half - 0.01).any():
            return False
        centre = corners.mean(0)
        radius = np.linalg.norm(corners - centre, axis=1).max()
        # only footprints whose bounding circles come close need the exact test
        near = np.linalg.norm(self._circles[:, :2] - centre, axis=1) < self._circles[:, 2] + radius + margin
        return not any(_overlap(corners, self.footprints[k], margin) for k in np.flatnonzero(near))

    def against(self, lo, hi, point, normal, delta: float, gap: float):
        """Place so the footprint's nearest side is ``gap`` from the line through ``point``
        with unit ``normal`` (pointing to the free side); yaw = angle(normal) + delta.
        Returns (x, y, yaw, corners)."""
        yaw = math.atan2(normal[1], normal[0]) + delta
        corners = _footprint(lo, hi, 0.0, 0.0, yaw)
        shift = gap - (corners @ normal).min()
        x, y = np.asarray(point) + shift * np.asarray(normal)
        return x, y, yaw, corners + np.array([x, y])


def _delta(rng, mode: str, kind: str) -> float:
    """Yaw relative to the layout's reference direction (a wall's inward normal, or from a
    table side back to the table for chairs)."""
    if mode == "uniform":
        return rng.uniform(-math.pi, math.pi)
    if mode == "layout":
        return rng.normal(0.0, math.radians(8.0 if kind == "wall" else 12.0))
    # unusual: turned away (to the wall / from the table) or sideways
    base = rng.choice([math.pi, math.pi, math.pi / 2, -math.pi / 2])
    return base + rng.uniform(-math.radians(25), math.radians(25))


def _place_objects(rng, mode: str, room: _Room, classes: list[int], groups: list[int]):
    """Place objects; ``groups[j]`` is the table index object j (a chair) belongs to, or -1.
    Returns a list of (class, shape, symmetry, x, y, yaw)."""
    placed = []
    table_spots = {}  # object index of a table -> its (x, y, yaw, lo, hi)
    for j, cls in enumerate(classes):
        shape, symmetry = _BUILDERS[cls](rng)
        lo, hi = shape.extents()
        near_wall = cls in _WALL_CLASSES or (cls in (CHAIR, TRASH_BIN) and rng.random() < 0.6)
        pose = None
        for attempt in range(25):
            free = attempt >= 15  # fall back to a free-standing object with any yaw
            if cls == TABLE and not free:
                x, y = rng.uniform(-1, 1, 2) * np.maximum(room.half - 1.0, 0.1)
                yaw = rng.integers(4) * math.pi / 2 + _delta(rng, mode if mode == "uniform" else "layout", "table")
                corners = _footprint(lo, hi, x, y, yaw)
            elif cls == CHAIR and groups[j] >= 0 and groups[j] in table_spots and not free:
                tx, ty, tyaw, tlo, thi = table_spots[groups[j]]
                side = rng.integers(4)  # the side of the table the chair stands at
                axis = np.array([[1.0, 0.0], [0.0, 1.0]])[side % 2] * (1 if side < 2 else -1)
                reach = (thi if side < 2 else -tlo)[side % 2]
                along = rng.uniform(-0.6, 0.6) * (thi - tlo)[1 - side % 2] / 2
                offset = axis * reach + np.array([[0.0, 1.0], [1.0, 0.0]])[side % 2] * along
                rot = _rotation_2d(tyaw)
                normal = rot @ axis
                point = np.array([tx, ty]) + rot @ offset
                delta = math.pi + _delta(rng, mode, "chair")  # facing back to the table
                x, y, yaw, corners = room.against(lo, hi, point, normal, delta, rng.uniform(0.05, 0.25))
            elif near_wall and not free:
                normal = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])[rng.integers(4)]
                tangent = np.abs(normal[::-1])
                point = -normal * room.half + tangent * room.half * rng.uniform(-0.9, 0.9)
                delta = rng.uniform(-math.pi, math.pi) if cls == TRASH_BIN else _delta(rng, mode, "wall")
                x, y, yaw, corners = room.against(lo, hi, point, normal, delta, rng.uniform(0.02, 0.12))
            else:
                x, y = rng.uniform(-1, 1, 2) * room.half
                yaw = rng.uniform(-math.pi, math.pi)
                corners = _footprint(lo, hi, x, y, yaw)
            if room.fits(corners):
                pose = (x, y, yaw)
                break
        if pose is None:
            continue
        room.add(corners)
        if cls == TABLE:
            table_spots[j] = (*pose, lo, hi)
        placed.append((cls, shape, symmetry, *pose))
    return placed


def _compose(rng) -> tuple[list[int], list[int]]:
    """The scene's object classes (4-12) and, for chairs, the table they belong to."""
    total = int(rng.integers(4, 13))
    classes, groups = [], []
    for _ in range(int(rng.choice(3, p=[0.15, 0.6, 0.25]))):
        if total - len(classes) < 2:
            break
        table = len(classes)
        classes.append(TABLE)
        groups.append(-1)
        for _ in range(min(int(rng.integers(1, 5)), total - len(classes) - 1)):
            classes.append(CHAIR)
            groups.append(table)
    big = 0
    while len(classes) < total:
        cls = int(rng.choice(_FREE_CLASSES, p=_FREE_WEIGHTS))
        if cls in (BED, BATHTUB, SOFA):
            if big >= 1:
                continue
            big += 1
        classes.append(cls)
        groups.append(-1)
    return classes, groups


def _background(rng, room: _Room, height: float, num_clutter: int) -> _Shape:
    """Floor, walls (some with a gap, some missing) and clutter blobs, in the room frame."""
    s = _Shape()
    hx, hy = room.half
    s.box((-hx, -hy, -0.05), (hx, hy, 0.0), "Z")
    for wall in range(4):
        if rng.random() < 0.12:
            continue  # missing wall (open side of the scan)
        along = hy if wall < 2 else hx
        pieces = [(-along, along)]
        if rng.random() < 0.5:  # a doorway or window gap
            gap_w = rng.uniform(0.8, 1.6)
            g0 = rng.uniform(-along, along - gap_w)
            pieces = [(-along, g0), (g0 + gap_w, along)]
        for a0, a1 in pieces:
            if a1 - a0 < 0.05:
                continue
            if wall == 0:
                s.box((-hx - 0.1, a0, 0), (-hx, a1, height), "X")
            elif wall == 1:
                s.box((hx, a0, 0), (hx + 0.1, a1, height), "x")
            elif wall == 2:
                s.box((a0, -hy - 0.1, 0), (a1, -hy, height), "Y")
            else:
                s.box((a0, hy, 0), (a1, hy + 0.1, height), "y")
    for _ in range(num_clutter):
        size = rng.uniform(0.08, 0.45, 3)
        round_blob = rng.random() < 0.5
        if round_blob:
            size[1] = size[0]
        for _ in range(10):
            x, y = rng.uniform(-1, 1, 2) * (room.half - 0.3)
            corners = _footprint(-size / 2, size / 2, x, y, 0.0)  # clutter is axis-aligned in the room
            if room.fits(corners, margin=0.03):
                room.add(corners)
                if not round_blob:
                    s.box((x - size[0] / 2, y - size[1] / 2, 0), (x + size[0] / 2, y + size[1] / 2, size[2]), "xXyYZ")
                else:
                    s.cylinder(x, y, 0.0, size[2], size[0] / 2)
                    s.disk(x, y, size[2], size[0] / 2)
                break
    return s


def _visible(points: np.ndarray, normals: np.ndarray, camera: np.ndarray, resolution_deg: float) -> np.ndarray:
    """bool [M]: not back-facing the camera and not behind a nearer sample (spherical z-buffer)."""
    d = points - camera
    facing = (normals * d).sum(1) < 0
    two_sided = ~normals.any(1)
    r = np.linalg.norm(d, axis=1)
    step = math.radians(resolution_deg)
    az = ((np.arctan2(d[:, 1], d[:, 0]) + math.pi) / step).astype(np.int64)
    el = ((np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1])) + math.pi / 2) / step).astype(np.int64)
    cell = az * (int(math.pi / step) + 2) + el
    candidate = facing | two_sided
    depth = np.full((int(2 * math.pi / step) + 2) * (int(math.pi / step) + 2), np.inf)
    np.minimum.at(depth, cell[candidate], r[candidate])
    return candidate & (r <= depth[cell] * 1.04 + 0.04)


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
    hashes the generator's settings and this module's source, so a change of either generates
    anew. The first run writes the file (atomically), later runs read it; an unreadable file is
    generated anew with a warning. The rooms stay in memory, as ``cache: true`` keeps them.
    """

    def __init__(self, rooms: ProceduralIndoor, folder: str | Path):
        if rooms.transform is not None:
            raise ValueError("RoomFileCache keeps untransformed rooms: give it a ProceduralIndoor without transform")
        self.classes = rooms.classes
        settings = {k: v for k, v in vars(rooms).items() if k not in ("transform", "classes")}
        digest = hashlib.sha1(json.dumps(settings, sort_keys=True).encode())
        digest.update(Path(__file__).read_bytes())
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
