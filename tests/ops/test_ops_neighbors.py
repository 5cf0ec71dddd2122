import numpy as np
import pytest
import torch
from ops_clouds import ALL_CLOUDS, grid_cloud, random_cloud, room_cloud

import eon.ops.neighbors as neighbors
from eon.geometry.group import rotate_points_by_element
from eon.ops import ball_query, knn
from eon.ops.cpu_fast import ball_query_np


def centers_of(xyz, s=120, seed=1):
    """Some cloud points plus some points off the cloud (possibly empty balls)."""
    g = torch.Generator().manual_seed(seed)
    pick = torch.randperm(xyz.shape[1], generator=g)[: s // 2]
    off = torch.rand(xyz.shape[0], s - len(pick), 3, generator=g) * 10 - 1
    return torch.cat([xyz[:, pick], off], dim=1)


def reference_ball_query(xyz, centers, radius, k):
    """Brute force on one cloud, float32 squared distances written out per coordinate."""
    r2 = np.float32(radius) * np.float32(radius)
    idx, count = np.zeros((len(centers), k), np.int64), np.zeros(len(centers), np.int64)
    for s, c in enumerate(centers):
        d = xyz - c
        hits = np.flatnonzero(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2] < r2)[:k]
        count[s] = len(hits)
        idx[s] = hits[0] if len(hits) else 0
        idx[s, : len(hits)] = hits
    return idx, count


def reference_knn(xyz, query, k):
    d = xyz[None] - query[:, None]
    d2 = d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2]
    order = np.stack([np.lexsort((np.arange(len(xyz)), row))[:k] for row in d2])
    return order


# ---- ball query -------------------------------------------------------------------------------

@pytest.mark.parametrize("backend", ["torch", "fast"])
def test_ball_query_hand_built(backend):
    xyz = torch.tensor([[[0, 0, 0], [5, 0, 0], [0.1, 0, 0], [0.5, 0, 0], [0.05, 0, 0], [0, 0.2, 0]]])
    centers = torch.tensor([[[0.0, 0, 0], [100.0, 0, 0], [5.0, 0, 0]]])
    idx, count = ball_query(xyz.float(), centers, 0.5, 4, backend=backend)
    # index order (not distance order); the point at exactly the radius (0.5) is outside
    assert idx[0, 0].tolist() == [0, 2, 4, 5]
    assert idx[0, 1].tolist() == [0, 0, 0, 0] and count[0, 1] == 0  # empty ball
    assert idx[0, 2].tolist() == [1, 1, 1, 1] and count[0, 2] == 1  # padded with the first hit
    assert count[0, 0] == 4
    idx, count = ball_query(xyz.float(), centers, 0.5, 2, backend=backend)
    assert idx[0, 0].tolist() == [0, 2] and count[0, 0] == 2  # count = min(hits, k)
    idx, count = ball_query(xyz.float(), centers, 0.5, 9, backend=backend)  # k > P
    assert idx[0, 0].tolist() == [0, 2, 4, 5, 0, 0, 0, 0, 0] and count[0, 0] == 4


@pytest.mark.parametrize("cloud", list(ALL_CLOUDS))
@pytest.mark.parametrize("radius, k", [(0.25, 8), (0.6, 32), (3.0, 16)])
def test_ball_query_paths_agree_with_reference(cloud, radius, k):
    xyz = ALL_CLOUDS[cloud]()
    centers = centers_of(xyz)
    a = ball_query(xyz, centers, radius, k, backend="torch")
    b = ball_query(xyz, centers, radius, k, backend="fast")
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    ref_idx, ref_count = reference_ball_query(xyz[0].numpy(), centers[0].numpy(), radius, k)
    np.testing.assert_array_equal(b[0][0].numpy(), ref_idx)
    np.testing.assert_array_equal(b[1][0].numpy(), ref_count)


@pytest.mark.parametrize("backend", ["torch", "fast"])
@pytest.mark.parametrize("cloud", ["room", "grid"])
def test_ball_query_same_indices_under_c4(backend, cloud):
    xyz = ALL_CLOUDS[cloud]()
    centers = centers_of(xyz)
    # a grid radius of exactly one spacing puts neighbours on the boundary: a sharp test
    idx, count = ball_query(xyz, centers, 0.25 if cloud == "grid" else 0.4, 16, backend=backend)
    for k in (1, 2, 3):
        rot = ball_query(rotate_points_by_element(xyz, k, 4), rotate_points_by_element(centers, k, 4),
                         0.25 if cloud == "grid" else 0.4, 16, backend=backend)
        assert torch.equal(rot[0], idx) and torch.equal(rot[1], count)


def test_chunking_does_not_change_results(monkeypatch):
    xyz = room_cloud()
    centers = centers_of(xyz)
    full = ball_query(xyz, centers, 0.5, 16, backend="torch")
    knn_full = knn(xyz, centers, 5, backend="torch")
    monkeypatch.setattr(neighbors, "chunk_size", lambda rows: 7)
    assert all(torch.equal(u, v) for u, v in zip(full, ball_query(xyz, centers, 0.5, 16, backend="torch")))
    assert all(torch.equal(u, v) for u, v in zip(knn_full, knn(xyz, centers, 5, backend="torch")))
    small = ball_query_np(xyz[0].numpy(), centers[0].numpy(), np.float32(0.25), 0.5, 16, max_cells=8)  # coarse cells: same hits
    assert np.array_equal(small[0], full[0][0].numpy()) and np.array_equal(small[1], full[1][0].numpy())


def test_ball_query_empty_centres_and_errors():
    xyz = random_cloud()
    idx, count = ball_query(xyz, xyz[:, :0], 0.3, 8)
    assert idx.shape == (2, 0, 8) and count.shape == (2, 0)
    idx, count = ball_query(xyz[:0], xyz[:0, :5], 0.3, 8)
    assert idx.shape == (0, 5, 8) and count.shape == (0, 5)
    with pytest.raises(ValueError, match="radius"):
        ball_query(xyz, xyz[:, :4], 0.0, 8)
    with pytest.raises(ValueError, match="radius"):
        ball_query(xyz, xyz[:, :4], float("nan"), 8)
    with pytest.raises(ValueError, match="k must"):
        ball_query(xyz, xyz[:, :4], 0.3, 0)
    with pytest.raises(ValueError, match="centers contains NaN"):
        ball_query(xyz, torch.full((2, 3, 3), float("nan")), 0.3, 8)
    with pytest.raises(ValueError, match="batch sizes differ"):
        ball_query(xyz, xyz[:1, :4], 0.3, 8)
    with pytest.raises(ValueError, match="empty"):
        ball_query(xyz[:, :0], xyz[:, :4], 0.3, 8)


# ---- k nearest neighbours ---------------------------------------------------------------------

@pytest.mark.parametrize("cloud", list(ALL_CLOUDS))
@pytest.mark.parametrize("k", [1, 3, 16])
def test_knn_paths_agree_with_reference(cloud, k):
    xyz = ALL_CLOUDS[cloud]()
    query = centers_of(xyz)
    d_a, i_a = knn(xyz, query, k, backend="torch")
    d_b, i_b = knn(xyz, query, k, backend="fast")
    assert torch.equal(i_a, i_b) and torch.equal(d_a, d_b)
    for b in range(xyz.shape[0]):
        np.testing.assert_array_equal(i_b[b].numpy(), reference_knn(xyz[b].numpy(), query[b].numpy(), k))
    assert (d_b[..., 1:] >= d_b[..., :-1]).all()


def test_knn_ties_go_to_the_lower_index():
    xyz = grid_cloud()  # the origin's 6 face neighbours are all at distance 0.25
    origin = torch.zeros(1, 1, 3)
    for backend in ("torch", "fast"):
        d2, idx = knn(xyz, origin, 4, backend=backend)
        expected = reference_knn(xyz[0].numpy(), origin[0].numpy(), 4)[0]
        assert idx[0, 0].tolist() == expected.tolist()
        assert d2[0, 0].tolist() == [0.0, 0.0625, 0.0625, 0.0625]


@pytest.mark.parametrize("backend", ["torch", "fast"])
def test_knn_same_indices_under_c4(backend):
    for xyz in (room_cloud(), grid_cloud()):
        query = centers_of(xyz)
        d2, idx = knn(xyz, query, 8, backend=backend)
        for k in (1, 2, 3):
            d2_r, idx_r = knn(rotate_points_by_element(xyz, k, 4), rotate_points_by_element(query, k, 4), 8,
                              backend=backend)
            assert torch.equal(idx_r, idx) and torch.equal(d2_r, d2)


def test_knn_dist2_is_differentiable_and_errors():
    xyz = random_cloud(batch=1, num=50).requires_grad_(True)
    d2, _ = knn(xyz, xyz[:, :5].detach(), 3)
    d2.sum().backward()
    assert xyz.grad is not None and torch.isfinite(xyz.grad).all()
    with pytest.raises(ValueError, match="k <= P"):
        knn(xyz, xyz[:, :5], 51)
    with pytest.raises(ValueError, match="query contains NaN"):
        knn(xyz.detach(), torch.full((1, 2, 3), float("nan")), 3)
    with pytest.raises(ValueError, match="dtype"):
        knn(xyz.detach(), xyz.detach().double(), 3)
