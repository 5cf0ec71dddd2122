"""Procedural rooms, part 2: the room (walls, floor, clutter), where its objects stand (layout,
uniform or unusual orientations) and what one point in the room sees all around (the full view's
occlusion)."""

from __future__ import annotations

import math

import numpy as np

from eon.data.synthetic.indoor.shapes import BATHTUB, BED, CHAIR, SOFA, TABLE, TRASH_BIN, _BUILDERS, _FREE_CLASSES, _FREE_WEIGHTS, _Shape, _WALL_CLASSES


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


