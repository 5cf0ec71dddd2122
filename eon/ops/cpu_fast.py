"""Fast CPU implementations (numba / numpy / scipy) of FPS, ball query and k-NN for one float32 cloud.

Each returns exactly the indices of the pure torch path: candidates may come from a grid or a k-d
tree (double precision), but selection always uses float32 squared distances computed as
``(dx*dx + dy*dy) + dz*dz`` (the torch formula, bit for bit) with the same tie rules.
This module is imported only when a fast path runs (``eon.ops`` imports it inside the ops), so
``import eon`` stays light; numba caches the compiled kernels next to this file.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# no fastmath: the squared distance must be the float32 ``(dx*dx + dy*dy) + dz*dz``
_compiled = njit(cache=True, nogil=True)

# Relative slack for candidate radii (k-d tree, grid cells). Float32 squared distances are within
# ~5 * 2^-24 of the exact ones, so this is far more than enough; extra candidates are filtered out
# exactly.
_SLACK = 1e-5


def farthest_point_sample_np(xyz: np.ndarray, n: int, bucket: int = 64) -> np.ndarray:
    """FPS of one float32 cloud [P,3] -> int64 [n], starting at 0, ties to the lowest index.

    Exact FPS with bucket pruning (the idea of QuickFPS), compiled by numba: the points are
    binned in a grid of about P / ``bucket`` cells; each cell keeps its bounding box and its best
    (largest min-distance, lowest index). A pick c can only lower the min-distance of a point
    closer to c than that point's current min-distance, so a cell whose box lies farther from c
    than its best distance is skipped whole; the next pick is the best over the cells.
    """
    return _fps_buckets(np.ascontiguousarray(xyz, np.float32), int(n), int(bucket))


@_compiled
def _counting_sort(key, num_cells):  # pragma: no cover - compiled by numba
    """(start [num_cells+1], order [P]): the points of cell c are order[start[c]:start[c+1]], in
    index order."""
    start = np.zeros(num_cells + 1, np.int64)
    for p in range(key.shape[0]):
        start[key[p] + 1] += 1
    for c in range(num_cells):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(key.shape[0], np.int64)
    for p in range(key.shape[0]):
        order[fill[key[p]]] = p
        fill[key[p]] += 1
    return start, order


@_compiled
def _fps_buckets(xyz, n, bucket):  # pragma: no cover - compiled by numba
    num = xyz.shape[0]
    lo = np.empty(3, np.float64)
    extent = np.empty(3, np.float64)
    for a in range(3):
        lo[a] = xyz[:, a].min()
        extent[a] = max(np.float64(xyz[:, a].max()) - lo[a], 1e-9)
    side = (extent[0] * extent[1] * extent[2] / max(1.0, num / bucket)) ** (1.0 / 3.0)
    dims = np.empty(3, np.int64)
    for a in range(3):
        dims[a] = min(max(int(np.ceil(extent[a] / side)), 1), 1 << 10)
    key = np.empty(num, np.int64)
    for p in range(num):
        cell = 0
        for a in range(3):
            cell = cell * dims[a] + min(int((xyz[p, a] - lo[a]) / extent[a] * dims[a]), dims[a] - 1)
        key[p] = cell
    count, order = _counting_sort(key, dims[0] * dims[1] * dims[2])  # by cell, then index
    starts_list = [0]
    for c in range(len(count) - 1):
        if count[c + 1] > count[c]:
            starts_list.append(count[c + 1])
    starts = np.array(starts_list, np.int64)  # non-empty cells only
    xs = np.empty((num, 3), np.float32)
    for q in range(num):
        for a in range(3):
            xs[q, a] = xyz[order[q], a]
    num_cells = starts.shape[0] - 1
    dist = np.full(num, np.inf, np.float32)
    box_lo = np.empty((num_cells, 3), np.float64)
    box_hi = np.empty((num_cells, 3), np.float64)
    best_d = np.full(num_cells, np.inf, np.float32)  # per cell: largest min-distance ...
    best_i = np.empty(num_cells, np.int64)  # ... and the lowest original index holding it
    for b in range(num_cells):
        best_i[b] = order[starts[b]]
        for a in range(3):
            box_lo[b, a] = xs[starts[b], a]
            box_hi[b, a] = xs[starts[b], a]
        for q in range(starts[b], starts[b + 1]):
            best_i[b] = min(best_i[b], order[q])
            for a in range(3):
                box_lo[b, a] = min(box_lo[b, a], xs[q, a])
                box_hi[b, a] = max(box_hi[b, a], xs[q, a])
    position = np.empty(num, np.int64)  # original index -> sorted position
    for q in range(num):
        position[order[q]] = q
    out = np.zeros(n, np.int64)
    j = position[0]
    for i in range(1, n):
        x0, x1, x2 = xs[j, 0], xs[j, 1], xs[j, 2]
        for b in range(num_cells):
            gap = 0.0
            for a in range(3):
                c = np.float64(xs[j, a])
                t = max(box_lo[b, a] - c, c - box_hi[b, a], 0.0)
                gap += t * t
            if gap * (1.0 - _SLACK) >= best_d[b]:
                continue  # no point of this cell is closer to the pick than its min-distance
            bd = np.float32(-1.0)
            bi = num
            for q in range(starts[b], starts[b + 1]):
                dx = xs[q, 0] - x0
                dy = xs[q, 1] - x1
                dz = xs[q, 2] - x2
                d = (dx * dx + dy * dy) + dz * dz
                if d < dist[q]:
                    dist[q] = d
                d = dist[q]
                if d > bd or (d == bd and order[q] < bi):
                    bd = d
                    bi = order[q]
            best_d[b] = bd
            best_i[b] = bi
        bd = best_d[0]
        bi = best_i[0]
        for b in range(1, num_cells):
            d = best_d[b]
            if d > bd or (d == bd and best_i[b] < bi):
                bd = d
                bi = best_i[b]
        out[i] = bi
        j = position[bi]
    return out


def ball_query_np(xyz: np.ndarray, centers: np.ndarray, r2: np.float32, radius: float, k: int,
                  max_cells: int = 1 << 22) -> tuple[np.ndarray, np.ndarray]:
    """Ball query of one cloud: xyz [P,3], centers [S,3] float32 -> (idx int64 [S,k], count [S]).

    Compiled by numba: the points are binned in a grid of cells at least ``radius`` wide (wider
    when more than ``max_cells`` cells would be needed), so a centre's hits lie in its 27
    surrounding cells; the float32 test ``d2 < r2`` decides exactly and the hits are ordered by
    point index.
    """
    num_centers = centers.shape[0]
    if num_centers == 0:
        return np.zeros((0, k), np.int64), np.zeros(0, np.int64)
    lo = np.minimum(xyz.min(0), centers.min(0)).astype(np.float64)
    extent = np.maximum(xyz.max(0), centers.max(0)).astype(np.float64) - lo
    cell = radius * (1.0 + _SLACK)
    while np.prod(np.floor(extent / cell) + 1) > max_cells:
        cell *= 2.0
    dims = (np.floor(extent / cell) + 1).astype(np.int64)
    return _ball_query_grid(np.ascontiguousarray(xyz, np.float32), np.ascontiguousarray(centers, np.float32),
                                       np.float32(r2), int(k), lo, float(cell), dims)


@_compiled
def _ball_query_grid(xyz, centers, r2, k, lo, cell, dims):  # pragma: no cover - compiled by numba
    num, num_centers = xyz.shape[0], centers.shape[0]
    nx, ny, nz = dims[0], dims[1], dims[2]
    cell_of = np.empty(num, np.int64)
    for p in range(num):
        ix = min(int((xyz[p, 0] - lo[0]) / cell), nx - 1)
        iy = min(int((xyz[p, 1] - lo[1]) / cell), ny - 1)
        iz = min(int((xyz[p, 2] - lo[2]) / cell), nz - 1)
        cell_of[p] = (ix * ny + iy) * nz + iz
    start, members = _counting_sort(cell_of, nx * ny * nz)
    idx = np.zeros((num_centers, k), np.int64)
    count = np.zeros(num_centers, np.int64)
    hits = np.empty(num, np.int64)
    for s in range(num_centers):
        x0, x1, x2 = centers[s, 0], centers[s, 1], centers[s, 2]
        cx = min(int((x0 - lo[0]) / cell), nx - 1)
        cy = min(int((x1 - lo[1]) / cell), ny - 1)
        cz = min(int((x2 - lo[2]) / cell), nz - 1)
        found = 0
        for ix in range(max(cx - 1, 0), min(cx + 2, nx)):
            for iy in range(max(cy - 1, 0), min(cy + 2, ny)):
                for iz in range(max(cz - 1, 0), min(cz + 2, nz)):
                    c = (ix * ny + iy) * nz + iz
                    for q in range(start[c], start[c + 1]):
                        p = members[q]
                        dx = xyz[p, 0] - x0
                        dy = xyz[p, 1] - x1
                        dz = xyz[p, 2] - x2
                        if (dx * dx + dy * dy) + dz * dz < r2:
                            hits[found] = p
                            found += 1
        if found == 0:
            continue
        first = np.sort(hits[:found])
        used = min(found, k)
        for j in range(k):
            idx[s, j] = first[j] if j < used else first[0]
        count[s] = used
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


def kernel_sum_np(influence: np.ndarray, features: np.ndarray, order: np.ndarray) -> np.ndarray:
    """KPConv's contraction over neighbours, skipping zero influence: influence [M,K,n], features
    [M,G,n,C], order int64 [G,K] -> [M,G,K,C] with ``out[m,g,k] = sum_j influence[m, order[g,k], j]
    * features[m,g,j]``, each sum taken in neighbour order (so a permutation of the influence rows
    permutes the result bitwise: the C_N layer stays exactly equivariant)."""
    out = np.zeros((influence.shape[0], features.shape[1], order.shape[1], features.shape[3]), features.dtype)
    _kernel_sum(influence, features, order, out)
    return out


def kernel_sum_backward_np(influence, features, order, grad_out, need_features: bool, need_influence: bool):
    """Gradients of `kernel_sum_np` w.r.t. features [M,G,n,C] and influence [M,K,n] (each None
    when not needed); zero influence passes no gradient (it is the flat side of the clamp)."""
    grad_features = np.zeros_like(features) if need_features else np.zeros((0, 0, 0, 0), features.dtype)
    grad_influence = np.zeros_like(influence) if need_influence else np.zeros((0, 0, 0), influence.dtype)
    _kernel_sum_backward(influence, features, order, grad_out, grad_features, grad_influence,
                         need_features, need_influence)
    return (grad_features if need_features else None), (grad_influence if need_influence else None)


@_compiled
def _kernel_sum(influence, features, order, out):  # pragma: no cover - compiled by numba
    num, branches, channels = influence.shape[0], features.shape[1], features.shape[3]
    kernel, neighbours = order.shape[1], influence.shape[2]
    for m in range(num):
        for g in range(branches):
            for k in range(kernel):
                row = order[g, k]
                for j in range(neighbours):
                    h = influence[m, row, j]
                    if h != 0:
                        for c in range(channels):
                            out[m, g, k, c] += h * features[m, g, j, c]


@_compiled
def _kernel_sum_backward(influence, features, order, grad_out, grad_features, grad_influence,
                         need_features, need_influence):  # pragma: no cover - compiled by numba
    num, branches, channels = influence.shape[0], features.shape[1], features.shape[3]
    kernel, neighbours = order.shape[1], influence.shape[2]
    for m in range(num):
        for g in range(branches):
            for k in range(kernel):
                row = order[g, k]
                for j in range(neighbours):
                    h = influence[m, row, j]
                    if h != 0:
                        if need_features:
                            for c in range(channels):
                                grad_features[m, g, j, c] += h * grad_out[m, g, k, c]
                        if need_influence:
                            acc = grad_out[m, g, k, 0] * features[m, g, j, 0]
                            for c in range(1, channels):
                                acc += grad_out[m, g, k, c] * features[m, g, j, c]
                            grad_influence[m, row, j] += acc
