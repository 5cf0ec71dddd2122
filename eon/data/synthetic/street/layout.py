"""Procedural streets, the layout: the road, lanes, parking, buildings and where the objects stand."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from eon.data.synthetic.indoor.layout import _footprint, _Room
from eon.data.synthetic.street.objects import BOX, CYLINDER_Z, ELLIPSOID, build_object, place_parts
from eon.data.synthetic.street.rig import CAR, CYCLIST, PEDESTRIAN, SENSOR_HEIGHT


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


