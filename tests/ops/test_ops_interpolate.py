import numpy as np
import pytest
import torch
from ops_clouds import random_cloud, room_cloud

from eon.ops import gather, gather_by_branch, three_interpolate


def reference_three_interpolate(query, known, feats):
    """Brute-force numpy, float64: 3 nearest by squared distance, weights 1/(d + 1e-8) normalised."""
    out = np.zeros((len(query), *feats.shape[1:]))
    for q, p in enumerate(query):
        d2 = ((known - p) ** 2).sum(1)
        near = np.argsort(d2, kind="stable")[:3]
        w = 1.0 / (np.sqrt(d2[near]) + 1e-8)
        out[q] = np.tensordot(w / w.sum(), feats[near], axes=1)
    return out


@pytest.mark.parametrize("backend", ["torch", "fast"])
def test_three_interpolate_matches_brute_force(backend):
    query = room_cloud(batch=2, num=600)
    known = query[:, ::5]
    feats = torch.randn(2, known.shape[1], 4, 3)  # a trailing [C, G] feature shape
    out = three_interpolate(query, known, feats, backend=backend)
    assert out.shape == (2, 600, 4, 3)
    for b in range(2):
        ref = reference_three_interpolate(query[b].double().numpy(), known[b].double().numpy(), feats[b].double().numpy())
        np.testing.assert_allclose(out[b].numpy(), ref, rtol=1e-4, atol=1e-5)


def test_known_points_keep_their_features_and_constants_stay_constant():
    known = random_cloud(batch=1, num=200)
    feats = torch.randn(1, 200, 8)
    out = three_interpolate(known, known, feats)  # d = 0 dominates: weight ~ 1 - 1e-8
    torch.testing.assert_close(out, feats, rtol=1e-5, atol=1e-5)
    ones = three_interpolate(random_cloud(batch=1, num=300, seed=3), known, torch.ones(1, 200, 2))
    torch.testing.assert_close(ones, torch.ones(1, 300, 2))


def test_fewer_than_three_known_points():
    query = random_cloud(batch=1, num=10)
    out = three_interpolate(query, query[:, :2], torch.tensor([[[1.0], [3.0]]]))
    assert out.shape == (1, 10, 1) and ((out >= 1) & (out <= 3)).all()


def test_three_interpolate_gradient_is_the_weights():
    query = random_cloud(batch=1, num=30, seed=4).double()
    known = random_cloud(batch=1, num=8, seed=5).double()
    feats = torch.randn(1, 8, 2, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda f: three_interpolate(query, known, f), (feats,))
    q32 = query.float().requires_grad_(True)
    assert not three_interpolate(q32, known.float(), feats.detach().float()).requires_grad  # weights are constants


def test_gather_shapes_values_and_gradient():
    x = torch.randn(2, 10, 4, 3, requires_grad=True)
    idx = torch.tensor([[[0, 1], [9, 9], [3, 0]], [[5, 5], [5, 5], [2, 7]]])
    out = gather(x, idx)
    assert out.shape == (2, 3, 2, 4, 3)
    assert torch.equal(out[1, 2, 1], x[1, 7]) and torch.equal(out[0, 1, 0], x[0, 9])
    out.sum().backward()
    counts = torch.stack([torch.bincount(row.flatten(), minlength=10) for row in idx]).float()
    torch.testing.assert_close(x.grad, counts.view(2, 10, 1, 1).expand(2, 10, 4, 3))
    assert gather(x, idx[:, 0, 0]).shape == (2, 4, 3)  # idx [B] -> one point per batch item


def test_gather_by_branch_is_the_grouping_with_the_group_axis_moved_first():
    x = torch.randn(2, 10, 4, 3, requires_grad=True)  # [B,P,C,G]
    idx = torch.tensor([[[0, 1], [9, 9], [3, 0]], [[5, 5], [5, 5], [2, 7]]])
    out = gather_by_branch(x, idx)
    assert out.shape == (2, 3, 3, 2, 4) and out.is_contiguous()
    assert torch.equal(out, gather(x, idx).permute(0, 1, 4, 2, 3))
    out.sum().backward()
    counts = torch.stack([torch.bincount(row.flatten(), minlength=10) for row in idx]).float()
    torch.testing.assert_close(x.grad, counts.view(2, 10, 1, 1).expand(2, 10, 4, 3))
    with pytest.raises(ValueError, match=r"indices must lie in \[0, 10\)"):
        gather_by_branch(x, torch.full((2, 3, 2), 10))
    with pytest.raises(ValueError, match=r"\[B,P,C,G\]"):
        gather_by_branch(x[..., 0], idx)


def test_gather_and_interpolate_errors():
    x = torch.randn(2, 10, 4)
    with pytest.raises(ValueError, match=r"indices must lie in \[0, 10\)"):
        gather(x, torch.full((2, 3), 10))
    with pytest.raises(ValueError, match="long tensor"):
        gather(x, torch.zeros(2, 3, dtype=torch.int32))
    with pytest.raises(ValueError, match="B=2"):
        gather(x, torch.zeros(3, 3, dtype=torch.long))
    with pytest.raises(ValueError, match="known_features"):
        three_interpolate(random_cloud(), random_cloud(num=20), torch.randn(2, 19, 4))
    with pytest.raises(ValueError, match="known contains NaN"):
        three_interpolate(random_cloud(), torch.full((2, 5, 3), float("nan")), torch.randn(2, 5, 4))
