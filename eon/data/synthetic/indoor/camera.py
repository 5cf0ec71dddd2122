"""Procedural rooms, part 3: the single-view depth camera (``view="single"``), what one SUN RGB-D
frame is: a Kinect-like pinhole sensor at eye height in the room's free space, ray-cast against the
room's surfaces (the first surface along each ray, front faces only), with Kinect's depth noise.

Frames. room: the generator's (walls at x = +-W/2, y = +-L/2, floor z = 0). upright: SUN RGB-D's
upright depth frame (origin at the camera, z up, +y the camera's heading, x right). camera: x right,
y along the optical axis (y = depth), z the image's up; the upright frame pitched down.
"""

from __future__ import annotations

import math

import numpy as np

from eon.data.synthetic.indoor.layout import _Room, _rotation_2d
from eon.data.synthetic.indoor.shapes import _Shape, _box_faces

KINECT_IMAGE = (640, 480)  # depth image (width, height), pixels
KINECT_FOV_DEGREES = (57.0, 43.0)  # (horizontal, vertical) field of view, Kinect v1
KINECT_DEPTH_RANGE = (0.4, 4.5)  # (near, far) metres of depth: near mode's minimum, the range SUN RGB-D's sensors keep
# rays cast per frame, through distinct random pixels: VoteNet's SUN RGB-D data keeps 50k random
# points of each depth image (sunrgbd_pc_bbox_votes_50k)
VIEW_RAYS = 50_000
_TILE = 16  # side of the image tiles (pixels) that pair rays with the surfaces they may hit
_INSET = 1e-4  # object points are kept this far inside their box (float32 rounding keeps them in)


def kinect_depth_sigma(depth: np.ndarray) -> np.ndarray:
    """Axial (depth) noise std in metres at ``depth`` metres: Nguyen, Izadi, Lovell, "Modeling
    Kinect Sensor Noise for Improved 3D Reconstruction and Tracking", 3DIMPVT 2012 (their fit for
    surfaces turned less than ~60 degrees from the sensor)."""
    return 0.0012 + 0.0019 * (depth - 0.4) ** 2


class _Surfaces:
    """The room's surfaces in the room frame, each with its owner (0 background, k + 1 object k).

    quads: origin, u, v, normal [Q,3] (parallelograms origin + s u + t v, one-sided);
    cylinders [C,5] (cx, cy, z0, z1, r; vertical, open, two-sided); disks [D,4] (cx, cy, z, r;
    horizontal, facing up).
    """

    def __init__(self, shapes: list[_Shape], poses: np.ndarray):
        """shapes[j] in its local frame placed at poses[j] = (x, y, yaw) (the background at 0)."""
        quads, cylinders, disks = [], [], []
        for owner, (shape, (x, y, yaw)) in enumerate(zip(shapes, poses)):
            rot = _rotation_2d(yaw)
            if shape.boxes:
                origin, u, v, normal = _box_faces(shape)
                origin = np.concatenate([origin[:, :2] @ rot.T + (x, y), origin[:, 2:]], 1)
                u, v, normal = (np.concatenate([w[:, :2] @ rot.T, w[:, 2:]], 1) for w in (u, v, normal))
                quads.append((origin, u, v, normal, np.full(len(origin), owner)))
            if shape.cylinders:
                c = np.array(shape.cylinders)
                c[:, :2] = c[:, :2] @ rot.T + (x, y)
                cylinders.append((c, np.full(len(c), owner)))
            if shape.disks:
                d = np.array(shape.disks)
                d[:, :2] = d[:, :2] @ rot.T + (x, y)
                disks.append((d, np.full(len(d), owner)))
        self.origin, self.u, self.v, self.normal, self.quad_owner = (np.concatenate(a) for a in zip(*quads))
        self.cylinders, self.cylinder_owner = _stack(cylinders, 5)
        self.disks, self.disk_owner = _stack(disks, 4)

    def corners(self) -> np.ndarray:
        """[Q+C+D,8,3]: points whose convex hull holds each surface (quads, cylinders, disks)."""
        o, u, v = self.origin, self.u, self.v
        quad = np.stack([o, o + u, o + v, o + u + v], 1)
        c, d = self.cylinders, self.disks
        sx, sy = np.array([-1, 1, 1, -1]), np.array([-1, -1, 1, 1])
        ring = lambda cx, cy, r, z: np.stack([cx[:, None] + sx * r[:, None], cy[:, None] + sy * r[:, None],  # noqa: E731
                                              np.broadcast_to(z[:, None], (len(z), 4))], -1)
        cylinder = np.concatenate([ring(c[:, 0], c[:, 1], c[:, 4], c[:, 2]), ring(c[:, 0], c[:, 1], c[:, 4], c[:, 3])], 1)
        disk = ring(d[:, 0], d[:, 1], d[:, 3], d[:, 2])
        return np.concatenate([np.concatenate([quad, quad], 1), cylinder, np.concatenate([disk, disk], 1)])

    def facing(self, camera: np.ndarray) -> np.ndarray:
        """bool [Q+C+D]: the surface may face a camera at ``camera`` [3] (room frame): quads whose
        front side it is on, every cylinder, disks below it."""
        quads = ((camera - self.origin) * self.normal).sum(1) > 0
        return np.concatenate([quads, np.ones(len(self.cylinders), bool), self.disks[:, 2] < camera[2]])

    def owners(self) -> np.ndarray:
        return np.concatenate([self.quad_owner, self.cylinder_owner, self.disk_owner])


def _stack(rows: list, width: int) -> tuple[np.ndarray, np.ndarray]:
    if not rows:
        return np.zeros((0, width)), np.zeros(0, dtype=np.int64)
    return np.concatenate([r[0] for r in rows]), np.concatenate([r[1] for r in rows])


def _ranges(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(which [M], offset [M]): for each j, counts[j] rows (j, 0), (j, 1), ..., (j, counts[j] - 1)."""
    which = np.repeat(np.arange(len(counts)), counts)
    offset = np.arange(len(which)) - np.repeat(np.cumsum(counts) - counts, counts)
    return which, offset


class DepthCamera:
    """A pinhole depth camera in the room.

    position [3] (room frame, metres); heading: the horizontal direction of the optical axis
    (radians, CCW from the room's +x); pitch: the optical axis tilted down by it (radians);
    fov: (horizontal, vertical) full angles, radians; depth_range: (near, far) metres along the
    optical axis, outside which the sensor reports nothing.
    """

    def __init__(self, position, heading: float, pitch: float, fov: tuple[float, float], depth_range: tuple[float, float]):
        self.position = np.asarray(position, dtype=np.float64)
        self.heading, self.pitch = float(heading), float(pitch)
        self.fov, self.depth_range = tuple(map(float, fov)), tuple(map(float, depth_range))

    @property
    def frame_yaw(self) -> float:
        """The yaw that turns room directions into upright ones (the heading onto +y)."""
        return math.pi / 2 - self.heading

    def upright_to_camera(self, points: np.ndarray) -> np.ndarray:
        """[N,3] upright frame -> [N,3] camera frame (x right, y depth, z the image's up)."""
        c, s = math.cos(self.pitch), math.sin(self.pitch)
        x, y, z = points[..., 0], points[..., 1], points[..., 2]
        return np.stack([x, c * y - s * z, s * y + c * z], -1)

    def _rays(self, pixels: np.ndarray) -> np.ndarray:
        """[N,3] room-frame directions through the centres of ``pixels`` (row-major indices into
        the KINECT_IMAGE), scaled to unit depth (so a ray's parameter is the depth)."""
        width, height = KINECT_IMAGE
        a = (2 * (pixels % width + 0.5) / width - 1) * math.tan(self.fov[0] / 2)
        b = (1 - 2 * (pixels // width + 0.5) / height) * math.tan(self.fov[1] / 2)
        c, s = math.cos(self.pitch), math.sin(self.pitch)
        upright = np.stack([a, c + b * s, b * c - s], 1)  # a right + forward + b up, camera axes in the upright frame
        upright[:, :2] = upright[:, :2] @ _rotation_2d(-self.frame_yaw).T
        return upright

    def _pairs(self, surfaces: _Surfaces, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(surface [M], ray [M]): every pair of a surface that may face the camera and a ray
        through an image tile that the projection of the surface's part in front of the camera
        touches (pixels: row-major indices into the KINECT_IMAGE)."""
        width, height = KINECT_IMAGE
        tiles_x, tiles_y = -(-width // _TILE), -(-height // _TILE)
        tile = (pixels // width) // _TILE * tiles_x + (pixels % width) // _TILE
        order = np.argsort(tile, kind="stable")
        start = np.searchsorted(tile[order], np.arange(tiles_x * tiles_y + 1))
        corners = surfaces.corners() - self.position
        corners[..., :2] = corners[..., :2] @ _rotation_2d(self.frame_yaw).T
        cam = self.upright_to_camera(corners)  # [S,8,3]
        # the hull's part in front of the plane depth = eps: its corners there, and where its edges cross the plane
        eps = 1e-2
        i, j = np.triu_indices(8, 1)
        da, db = cam[:, i, 1], cam[:, j, 1]
        cross = (da > eps) != (db > eps)
        with np.errstate(divide="ignore", invalid="ignore"):
            w = np.where(cross, (eps - da) / (db - da), 0.0)
        points = np.concatenate([cam, cam[:, i] + w[..., None] * (cam[:, j] - cam[:, i])], 1)  # [S,36,3]
        valid = np.concatenate([cam[..., 1] > eps, cross], 1) & surfaces.facing(self.position)[:, None]
        depth = np.where(valid, points[..., 1], 1.0)
        u = (points[..., 0] / depth / math.tan(self.fov[0] / 2) + 1) * width / 2
        v = (1 - points[..., 2] / depth / math.tan(self.fov[1] / 2)) * height / 2
        lo = lambda a: np.floor(np.where(valid, a, np.inf).min(1).clip(-1, 1e6) / _TILE)  # noqa: E731
        hi = lambda a: np.floor(np.where(valid, a, -np.inf).max(1).clip(-1, 1e6) / _TILE)  # noqa: E731
        x0, x1 = lo(u).clip(0, tiles_x).astype(np.int64), hi(u).clip(-1, tiles_x - 1).astype(np.int64)
        y0, y1 = lo(v).clip(0, tiles_y).astype(np.int64), hi(v).clip(-1, tiles_y - 1).astype(np.int64)
        nx, ny = (x1 - x0 + 1).clip(0), (y1 - y0 + 1).clip(0)
        surface, k = _ranges(nx * ny)
        cell = (y0[surface] + k // nx[surface]) * tiles_x + x0[surface] + k % nx[surface]
        which, offset = _ranges(start[cell + 1] - start[cell])
        return surface[which], order[start[cell[which]] + offset]

    def cast(self, surfaces: _Surfaces, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The first front-facing surface along each pixel's ray: (depth [N] metres, inf where the
        ray hits nothing; owner [N], -1 where nothing; directions [N,3] room frame, unit depth)."""
        dirs = self._rays(pixels)
        surface, ray = self._pairs(surfaces, pixels)
        nq, nc = len(surfaces.origin), len(surfaces.cylinders)
        t = np.full(len(ray), np.inf)
        with np.errstate(divide="ignore", invalid="ignore"):
            q = surface < nq
            t[q] = _hit_quads(surfaces, surface[q], self.position, dirs[ray[q]])
            c = (surface >= nq) & (surface < nq + nc)
            t[c] = _hit_cylinders(surfaces.cylinders[surface[c] - nq], self.position, dirs[ray[c]])
            d = surface >= nq + nc
            t[d] = _hit_disks(surfaces.disks[surface[d] - nq - nc], self.position, dirs[ray[d]])
        hit = np.isfinite(t)
        surface, ray, t = surface[hit], ray[hit], t[hit]
        depth = np.full(len(pixels), np.inf)
        np.minimum.at(depth, ray, t)
        first = t == depth[ray]
        owner = np.full(len(pixels), -1)
        owner[ray[first]] = surfaces.owners()[surface[first]]
        return depth, owner, dirs

    def measure(self, rng: np.random.Generator, depth: np.ndarray, owner: np.ndarray, dirs: np.ndarray,
                boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """What the sensor reports of the cast rays: Kinect depth noise along each ray (an object's
        point kept inside its box [K,7], room frame, by clamping along the ray), and only depths in
        ``depth_range``. Returns (points [M,3] room frame, owner [M])."""
        seen = np.isfinite(depth)
        depth, owner, dirs = depth[seen], owner[seen], dirs[seen]
        measured = depth + rng.normal(0.0, 1.0, len(depth)) * kinect_depth_sigma(depth)
        obj = owner > 0
        lo, hi = _box_interval(boxes[owner[obj] - 1], self.position, dirs[obj])
        measured[obj] = np.clip(measured[obj], lo, hi)
        keep = (measured >= self.depth_range[0]) & (measured <= self.depth_range[1])
        keep[obj] &= lo <= hi
        return self.position + measured[keep, None] * dirs[keep], owner[keep]


def _hit_quads(s: _Surfaces, k: np.ndarray, camera: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Ray parameter [M] of the hit of ray (camera, d[M]) with front-facing quad k[M]; inf: none."""
    rel = s.origin - camera  # per quad: the plane's offset and the origin's edge coordinates seen from the camera
    uu, vv = s.u / (s.u * s.u).sum(1, keepdims=True), s.v / (s.v * s.v).sum(1, keepdims=True)
    offset, ou, ov = (rel * s.normal).sum(1)[k], (rel * uu).sum(1)[k], (rel * vv).sum(1)[k]
    dot = lambda w: d[:, 0] * w[k, 0] + d[:, 1] * w[k, 1] + d[:, 2] * w[k, 2]  # noqa: E731
    denom = dot(s.normal)
    t = offset / denom
    a, b = t * dot(uu) - ou, t * dot(vv) - ov
    hit = (denom < 0) & (t > 0) & (a >= 0) & (a <= 1) & (b >= 0) & (b <= 1)
    return np.where(hit, t, np.inf)


def _hit_cylinders(c: np.ndarray, camera: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Ray parameter [M] of the first hit with the open vertical cylinders c [M,5] (either side)."""
    ox, oy = camera[0] - c[:, 0], camera[1] - c[:, 1]
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = ox * d[:, 0] + oy * d[:, 1]
    disc = b * b - a * (ox * ox + oy * oy - c[:, 4] ** 2)
    root = np.sqrt(np.maximum(disc, 0.0))
    t = np.full(len(c), np.inf)
    for candidate in ((-b + root) / a, (-b - root) / a):  # the nearer root last, so it wins
        z = camera[2] + candidate * d[:, 2]
        ok = (disc >= 0) & (a > 0) & (candidate > 0) & (z >= c[:, 2]) & (z <= c[:, 3])
        t = np.where(ok, candidate, t)
    return t


def _hit_disks(c: np.ndarray, camera: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Ray parameter [M] of the hit with the upward-facing horizontal disks c [M,4]."""
    t = (c[:, 2] - camera[2]) / d[:, 2]
    x, y = camera[0] + t * d[:, 0] - c[:, 0], camera[1] + t * d[:, 1] - c[:, 1]
    hit = (d[:, 2] < 0) & (t > 0) & (x * x + y * y <= c[:, 3] ** 2)
    return np.where(hit, t, np.inf)


def _box_interval(boxes: np.ndarray, camera: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo [M], hi [M]): the ray parameters where ray (camera, d[M]) is inside boxes [M,7] shrunk
    by _INSET on every side (room frame); lo > hi where it misses."""
    rel = camera - boxes[:, :3]
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    o = np.stack([c * rel[:, 0] + s * rel[:, 1], c * rel[:, 1] - s * rel[:, 0], rel[:, 2]], 1)
    w = np.stack([c * d[:, 0] + s * d[:, 1], c * d[:, 1] - s * d[:, 0], d[:, 2]], 1)
    half = boxes[:, 3:6] / 2 - _INSET
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-half - o) / w, (half - o) / w
    return np.minimum(t1, t2).max(1), np.maximum(t1, t2).min(1)


def place_camera(rng: np.random.Generator, room: _Room, height: float, boxes: np.ndarray,
                 fov: tuple[float, float], depth_range: tuple[float, float]) -> DepthCamera:
    """A pose a person holding the sensor might take: standing 0.4-1.6 m in front of a wall (in
    free space, away from every footprint), the sensor at 1.0-1.6 m, pitched down by 5-20 degrees,
    heading into the room at an object (boxes [K,7], room frame) that stands in range and at most
    80 degrees off the wall's inward normal, give or take a quarter of the horizontal field of view;
    with no such object, into the room give or take 45 degrees."""
    side = int(rng.integers(4))
    normal = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])[side]  # the wall's inward normal
    tangent = np.abs(normal[::-1])
    half_across = float(np.abs(normal) @ room.half)
    for _ in range(30):
        back = min(rng.uniform(0.4, 1.6), half_across)
        xy = -normal * room.half + normal * back + tangent * room.half * rng.uniform(-0.8, 0.8)
        if room.fits(xy + np.array([[-0.25, -0.25], [0.25, -0.25], [0.25, 0.25], [-0.25, 0.25]]), margin=0.0):
            break
    inward = math.atan2(normal[1], normal[0])
    to = boxes[:, :2] - xy
    distance = np.linalg.norm(to, axis=1)
    bearing = np.arctan2(to[:, 1], to[:, 0])
    off = np.abs(np.remainder(bearing - inward + math.pi, 2 * math.pi) - math.pi)
    targets = np.flatnonzero((distance > 0.8) & (distance < depth_range[1] - 0.3) & (off < math.radians(80)))
    if len(targets):
        heading = bearing[targets[rng.integers(len(targets))]] + rng.uniform(-1, 1) * fov[0] / 4
    else:
        heading = inward + rng.uniform(-1, 1) * math.radians(45)
    z = min(rng.uniform(1.0, 1.6), height - 0.2)
    return DepthCamera([xy[0], xy[1], z], heading, math.radians(rng.uniform(5.0, 20.0)), fov, depth_range)


def single_view(rng: np.random.Generator, room: _Room, height: float, shapes: list[_Shape], poses: np.ndarray,
                boxes: np.ndarray, fov: tuple[float, float], depth_range: tuple[float, float], min_object_points: int,
                attempts: int = 8) -> tuple[np.ndarray, np.ndarray, DepthCamera]:
    """One depth frame of the room: (points [M,3] room frame, owner [M] (0 background, k + 1 object
    k), the camera). Poses (`place_camera`) are drawn until one sees at least two objects (one, in
    a room of one) with ``min_object_points`` rays each; after ``attempts`` the pose that saw most.
    Each pose casts VIEW_RAYS rays through distinct random pixels of the KINECT_IMAGE."""
    surfaces = _Surfaces(shapes, poses)
    width, image_height = KINECT_IMAGE
    best, best_seen = None, -1
    for _ in range(attempts):
        camera = place_camera(rng, room, height, boxes, fov, depth_range)
        pixels = np.sort(rng.choice(width * image_height, VIEW_RAYS, replace=False))
        depth, owner, dirs = camera.cast(surfaces, pixels)
        in_range = (depth >= depth_range[0]) & (depth <= depth_range[1]) & (owner > 0)
        seen = int((np.bincount(owner[in_range], minlength=len(boxes) + 1)[1:] >= min_object_points).sum())
        if seen > best_seen:
            best, best_seen = (camera, depth, owner, dirs), seen
        if seen >= min(2, len(boxes)):
            break
    camera, depth, owner, dirs = best
    points, owner = camera.measure(rng, depth, owner, dirs, boxes)
    return points, owner, camera
