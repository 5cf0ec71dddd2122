"""Fast CPU implementations (numba / numpy / scipy) of FPS, ball query and k-NN for one float32 cloud.

Each returns exactly the indices of the pure torch path: candidates may come from a k-d tree
(double precision), but selection always uses float32 squared distances computed as
``(dx*dx + dy*dy) + dz*dz`` (the torch formula, bit for bit) with the same tie rules.
numba and scipy are imported inside the functions so that ``import eon`` stays light; numba caches
its compiled kernels next to this file.
"""

from __future__ import annotations

import numpy as np

# Relative slack for k-d tree candidate radii. Float32 squared distances are within ~5 * 2^-24 of
# the exact ones, so this is far more than enough; extra candidates are filtered out exactly.
_SLACK = 1e-5

def farthest_point_sample_np(xyz: np.ndarray, n: int, block: int = 64) -> np.ndarray:
    """FPS of one float32 cloud [P,3] -> int64 [n], starting at 0, ties to the lowest index.

    Exact FPS with local updates, compiled by numba: when point c is picked with min-distance
    dmax (the current maximum), only points closer than sqrt(dmax) to c can get a smaller
    min-distance, and they lie in a window of the points sorted along the widest axis. Each block
    of ``block`` sorted points keeps its best (distance, index), so a pick scans the window, the
    blocks it touched and the block maxima instead of every point.
    """
    axis = int(np.argmax(xyz.max(0) - xyz.min(0)))
    order = np.argsort(xyz[:, axis], kind="stable")
    xs = np.ascontiguousarray(xyz[order], dtype=np.float32)
    sorted_axis = xs[:, axis].astype(np.float64)
    start = int(np.flatnonzero(order == 0)[0])
    return _fps_kernel()(xs, sorted_axis, order.astype(np.int64), start, int(n), int(block))

_FPS_KERNEL = None

def _fps_kernel():
    global _FPS_KERNEL
    if _FPS_KERNEL is None:
        from numba import njit

        # no fastmath: the squared distance must be the float32 ``(dx*dx + dy*dy) + dz*dz``
        _FPS_KERNEL = njit(cache=True, nogil=True)(_fps_sorted)
    return _FPS_KERNEL

def _fps_sorted(xs, sorted_axis, order, start, n, block):  # pragma: no cover - compiled by numba
    num = xs.shape[0]
    num_blocks = (num + block - 1) // block
    dist = np.full(num, np.inf, np.float32)
    best_d = np.full(num_blocks, np.inf, np.float32)  # per block: largest min-distance ...
    best_i = np.zeros(num_blocks, np.int64)  # ... and the lowest original index holding it
    for b in range(num_blocks):
        lo_b = b * block
        hi_b = min(num, lo_b + block)
        m = order[lo_b]
        for q in range(lo_b + 1, hi_b):
            if order[q] < m:
                m = order[q]
        best_i[b] = m
    position = np.empty(num, np.int64)  # original index -> sorted position
    for q in range(num):
        position[order[q]] = q
    out = np.zeros(n, np.int64)
    j = start
    for i in range(1, n):
        c = sorted_axis[j]
        r = np.sqrt(np.float64(dist[j])) * (1.0 + 1e-3) + 1e-9 * (abs(c) + 1.0)
        lo = np.searchsorted(sorted_axis, c - r, "left")
        hi = np.searchsorted(sorted_axis, c + r, "right")
        x0, x1, x2 = xs[j, 0], xs[j, 1], xs[j, 2]
        for q in range(lo, hi):
            dx = xs[q, 0] - x0
            dy = xs[q, 1] - x1
            dz = xs[q, 2] - x2
            d = (dx * dx + dy * dy) + dz * dz
            if d < dist[q]:
                dist[q] = d
        for b in range(lo // block, (hi - 1) // block + 1):
            lo_b = b * block
            hi_b = min(num, lo_b + block)
            bd = dist[lo_b]
            bi = order[lo_b]
            for q in range(lo_b + 1, hi_b):
                d = dist[q]
                if d > bd or (d == bd and order[q] < bi):
                    bd = d
                    bi = order[q]
            best_d[b] = bd
            best_i[b] = bi
        bd = best_d[0]
        bi = best_i[0]
        for b in range(1, num_blocks):
            d = best_d[b]
            if d > bd or (d == bd and best_i[b] < bi):
                bd = d
                bi = best_i[b]
        out[i] = bi
        j = position[bi]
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
