"""Fast CPU implementations (numpy / scipy) of FPS, ball query and k-NN for one float32 cloud.

Each returns exactly the indices of the pure torch path: candidates may come from a k-d tree
(double precision), but selection always uses float32 squared distances computed as
``(dx*dx + dy*dy) + dz*dz`` (the torch formula, bit for bit) with the same tie rules.
scipy is imported inside the functions so that ``import eon`` stays light.
"""

from __future__ import annotations

import math

import numpy as np

# Relative slack for k-d tree candidate radii. Float32 squared distances are within ~5 * 2^-24 of
# the exact ones, so this is far more than enough; extra candidates are filtered out exactly.
_SLACK = 1e-5


def farthest_point_sample_np(xyz: np.ndarray, n: int, block: int = 512) -> np.ndarray:
    """FPS of one float32 cloud [P,3] -> int64 [n], starting at 0, ties to the lowest index.

    Exact FPS with local updates: when point c is picked with min-distance dmax (the current
    maximum), only points closer than sqrt(dmax) to c can get a smaller min-distance, and they lie
    in a window of the points sorted along the widest axis. Each point's float32 min-distance sits
    in the high word of an int64 key whose low word is ``0xFFFFFFFF - index``, so the int64 argmax
    is the farthest point with ties to the lowest index; block maxima make that argmax cheap.
    """
    num = xyz.shape[0]
    axis = int(np.argmax(xyz.max(0) - xyz.min(0)))
    order = np.argsort(xyz[:, axis], kind="stable")
    xs = xyz[order]
    x0, x1, x2 = (np.ascontiguousarray(xs[:, i]) for i in range(3))
    sorted_axis = xs[:, axis].astype(np.float64)
    num_blocks = -(-num // block)
    key = np.full(num_blocks * block, -1, np.int64)  # padding never wins the argmax
    key[:num] = 0xFFFFFFFF - order.astype(np.int64)
    assert np.little_endian, "the packed FPS key assumes a little-endian machine"
    dist = key.view(np.float32)[1::2]  # high words seen as float32 distances
    dist[:num] = np.inf
    key_blocks = key.reshape(num_blocks, block)
    block_max = key_blocks.max(1)
    out = np.zeros(n, np.int64)
    j = int(np.flatnonzero(order == 0)[0])
    for i in range(1, n):
        # a window wider than sqrt(dmax) only adds points whose distance will not change
        c = sorted_axis[j]
        r = math.sqrt(dist[j]) * (1.0 + 1e-3) + 1e-9 * (abs(c) + 1.0)
        lo = int(sorted_axis.searchsorted(c - r, "left"))
        hi = int(sorted_axis.searchsorted(c + r, "right"))
        t = x0[lo:hi] - x0[j]
        t *= t
        u = x1[lo:hi] - x1[j]
        u *= u
        t += u
        u = x2[lo:hi] - x2[j]
        u *= u
        t += u
        window = dist[lo:hi]
        np.minimum(window, t, out=window)
        b0, b1 = lo // block, (hi - 1) // block + 1
        key_blocks[b0:b1].max(1, out=block_max[b0:b1])
        b = int(block_max.argmax())
        j = b * block + int(key_blocks[b].argmax())
        out[i] = order[j]
    return out


def ball_query_np(xyz: np.ndarray, centers: np.ndarray, r2: np.float32, radius: float, k: int,
                  pair_budget: int = 1 << 22) -> tuple[np.ndarray, np.ndarray]:
    """Ball query of one cloud: xyz [P,3], centers [S,3] float32 -> (idx int64 [S,k], count [S]).

    Pairs within a slightly enlarged radius come from k-d trees, for runs of centres holding at
    most ``pair_budget`` pairs (one run unless the balls are huge); the float32 test ``d2 < r2``
    then decides exactly, and pairs are ordered by (centre, point index).
    """
    from scipy.spatial import cKDTree

    num, num_centers = xyz.shape[0], centers.shape[0]
    idx = np.zeros((num_centers, k), np.int64)
    count = np.zeros(num_centers, np.int64)
    if num_centers == 0:
        return idx, count
    tree = cKDTree(xyz)
    r_big = radius * (1.0 + _SLACK)
    starts = [0]
    if num_centers * num > pair_budget:
        pairs_so_far = np.cumsum(tree.query_ball_point(centers, r_big, return_length=True))
        while starts[-1] < num_centers:
            used = pairs_so_far[starts[-1] - 1] if starts[-1] else 0
            end = int(np.searchsorted(pairs_so_far, used + pair_budget, "right"))
            starts.append(max(end, starts[-1] + 1))
    else:
        starts.append(num_centers)
    for s0, s1 in zip(starts[:-1], starts[1:]):
        ctr = centers[s0:s1]
        pairs = cKDTree(ctr).sparse_distance_matrix(tree, r_big, output_type="ndarray")
        ci, pj = pairs["i"].astype(np.int64), pairs["j"].astype(np.int64)
        d = ctr[ci] - xyz[pj]
        dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
        hit = (dx * dx + dy * dy + dz * dz) < r2
        ci, pj = ci[hit], pj[hit]
        order = np.argsort(ci * num + pj)  # by centre, then point index
        ci, pj = ci[order], pj[order]
        hits = np.bincount(ci, minlength=len(ctr))
        rank = np.arange(len(ci)) - np.repeat(np.cumsum(hits) - hits, hits)
        keep = rank < k
        block = np.zeros((len(ctr), k), np.int64)
        block[ci[keep], rank[keep]] = pj[keep]
        cnt = np.minimum(hits, k)
        idx[s0:s1] = np.where(np.arange(k) < cnt[:, None], block, block[:, :1])
        count[s0:s1] = cnt
    return idx, count


def knn_np(xyz: np.ndarray, query: np.ndarray, k: int, extra: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """k nearest of one cloud: xyz [P,3], query [Q,3] -> (idx int64 [Q,k], exact bool [Q]).

    Takes ``k + extra`` k-d tree candidates and orders them by (float32 d2, index). A row is
    ``exact`` when its k-th float32 distance is clearly below the distance of every point that was
    not a candidate; the caller recomputes the other rows (ties at the boundary) by brute force.
    """
    from scipy.spatial import cKDTree

    num, num_q = xyz.shape[0], query.shape[0]
    if num_q == 0:
        return np.zeros((0, k), np.int64), np.ones(0, bool)
    kc = min(num, k + extra)
    tree_d, cand = cKDTree(xyz).query(query, k=kc)
    tree_d, cand = tree_d.reshape(num_q, kc), cand.reshape(num_q, kc).astype(np.int64)
    d = xyz[cand] - query[:, None, :]
    dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
    d2 = np.ascontiguousarray(dx * dx + dy * dy + dz * dz)
    key = (d2.view(np.int32).astype(np.int64) << 32) | cand
    key.sort(axis=1)
    idx = key[:, :k] & 0xFFFFFFFF
    kth = (key[:, k - 1] >> 32).astype(np.int32).view(np.float32)
    exact = np.full(num_q, kc == num)
    if kc < num:
        exact |= kth.astype(np.float64) < tree_d[:, -1] ** 2 * (1.0 - 1e-5)
    return idx, exact
