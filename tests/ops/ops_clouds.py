"""Small test clouds for tests/ops: random, room-like (planes + boxes), grid (many ties), duplicates."""

import numpy as np
import torch


def random_cloud(batch=2, num=1500, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(batch, num, 3, generator=g) * torch.tensor([8.0, 8.0, 3.0])


def room_cloud(batch=2, num=2000, seed=0):
    """Points on the floor, two walls and a few box surfaces of an 8 x 8 x 3 m room."""
    rng = np.random.default_rng(seed)
    clouds = []
    for _ in range(batch):
        k = num // 4
        floor = np.c_[rng.random(k) * 8, rng.random(k) * 8, np.zeros(k)]
        wall_a = np.c_[rng.random(k) * 8, np.zeros(k), rng.random(k) * 3]
        wall_b = np.c_[np.zeros(k), rng.random(k) * 8, rng.random(k) * 3]
        box = rng.random((num - 3 * k, 3))
        face = rng.integers(0, 3, len(box))
        box[np.arange(len(box)), face] = rng.integers(0, 2, len(box))
        box = box * [0.6, 0.6, 0.8] + np.c_[rng.integers(1, 7, (len(box), 2)), np.zeros(len(box))]
        pts = np.concatenate([floor, wall_a, wall_b, box])[rng.permutation(num)]
        clouds.append(torch.from_numpy(pts.astype(np.float32)))
    return torch.stack(clouds)


def grid_cloud(batch=1, side=12):
    """A regular grid centred at the origin: many exactly equal distances (ties)."""
    r = torch.arange(side, dtype=torch.float32) * 0.25 - 0.25 * (side // 2)
    pts = torch.stack(torch.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
    return pts.expand(batch, -1, -1).contiguous()


def duplicate_cloud(batch=2, distinct=300, copies=3, seed=0):
    """Every point repeated ``copies`` times, the copies spread over the index range."""
    g = torch.Generator().manual_seed(seed)
    base = torch.rand(batch, distinct, 3, generator=g) * 4
    return base.repeat(1, copies, 1)


ALL_CLOUDS = {"random": random_cloud, "room": room_cloud, "grid": grid_cloud, "duplicates": duplicate_cloud}
