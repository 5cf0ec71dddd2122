import math

import pytest
import torch

from eon.geometry.group import group_matrices, rotate_points_by_element
from eon.nn.kpconv import EquivariantKPConv, KPConv, kernel_point_disposition


def _rel(a, b):
    return ((a - b).abs().max() / b.abs().max().clamp_min(1e-12)).item()


def _neighbourhood(b=2, s=6, n=9, radius=0.5, seed=0):
    gen = torch.Generator().manual_seed(seed)
    direction = torch.randn(b, s, n, 3, generator=gen)
    rel = direction / direction.norm(dim=-1, keepdim=True) * radius * torch.rand(b, s, n, 1, generator=gen)
    rel[:, :, 0] = 0.0  # the centre is its own first neighbour
    return rel, gen


def test_kernel_points_are_fixed_and_spread():
    kp = kernel_point_disposition(0.3, 15)
    assert torch.equal(kp, kernel_point_disposition(0.3, 15))
    assert torch.equal(kp[0], torch.zeros(3))
    assert torch.allclose(kp[1:].norm(dim=-1), torch.full((14,), 0.66 * 0.3))
    d = torch.cdist(kp[1:], kp[1:]) + torch.eye(14)
    assert d.min() > 0.5 * 0.66 * 0.3  # no two shell points crowd together
    assert kp[1:].mean(0).norm() < 0.05 * 0.3  # the shell is balanced around the centre


def test_kpconv_matches_brute_force_loop():
    torch.manual_seed(0)
    conv = KPConv(2, 3, radius=0.5)
    rel, gen = _neighbourhood(b=1, s=3, n=5)
    feats = torch.randn(1, 3, 5, 2, generator=gen)
    mask = torch.rand(1, 3, 5, generator=gen) > 0.3
    out = conv(rel, feats, mask)
    extent = 0.5 / 2.5
    kp, w = conv.kernel_points.tolist(), conv.weight
    for s in range(3):
        ref = [0.0, 0.0, 0.0]
        for n in range(5):
            if not mask[0, s, n]:
                continue
            x = rel[0, s, n].tolist()
            for k in range(15):
                h = max(0.0, 1.0 - math.dist(x, kp[k]) / extent)
                for o in range(3):
                    ref[o] += h * sum(w[k, c, o].item() * feats[0, s, n, c].item() for c in range(2))
        assert torch.allclose(out[0, s], torch.tensor(ref), atol=1e-5, rtol=1e-5)
    assert out.abs().sum() > 0


def _rotate(rel, m, g):
    return rotate_points_by_element(rel, m, g)


@pytest.mark.parametrize("g,tol", [(4, 1e-5), (2, 1e-5), (8, 1e-4), (6, 1e-4)])
def test_equivariant_kpconv_rolls_with_rotation(g, tol):
    torch.manual_seed(0)
    conv = EquivariantKPConv(3, 4, radius=0.5, num_rotations=g)
    rel, gen = _neighbourhood()
    feats = torch.randn(2, 6, g, 9, 3, generator=gen)
    mask = torch.rand(2, 6, 9, generator=gen) > 0.2
    out = conv(rel, feats, mask)
    assert out.shape == (2, 6, 4, g)
    for m in range(1, g):
        rotated = conv(_rotate(rel, m, g), torch.roll(feats, m, -3), mask)
        assert _rel(rotated, torch.roll(out, m, -1)) < tol


@pytest.mark.parametrize("g", [4, 8])
def test_lift_from_plain_features_is_equivariant(g):
    torch.manual_seed(0)
    conv = EquivariantKPConv(2, 5, radius=0.5, num_rotations=g)
    rel, gen = _neighbourhood()
    feats = torch.randn(2, 6, 9, 2, generator=gen)
    out = conv(rel, feats)
    assert out.shape == (2, 6, 5, g)
    for m in range(1, g):
        assert _rel(conv(_rotate(rel, m, g), feats), torch.roll(out, m, -1)) < 1e-4
    assert _rel(out[..., 1], out[..., 0]) > 1e-2  # branches really differ


def test_branch_g_is_plain_kpconv_on_inverse_rotated_input():
    torch.manual_seed(0)
    g = 4
    eqv = EquivariantKPConv(3, 4, radius=0.5, num_rotations=g)
    plain = KPConv(3, 4, radius=0.5)
    plain.load_state_dict(eqv.state_dict())
    rel, gen = _neighbourhood()
    feats = torch.randn(2, 6, g, 9, 3, generator=gen)
    out = eqv(rel, feats)
    rot = group_matrices(g)
    for k in range(g):
        ref = plain(rel @ rot[k], feats[:, :, k])  # row vectors: x @ R == R^-1 x
        assert _rel(out[..., k], ref) < 1e-6


def test_one_rotation_equals_plain_exactly():
    torch.manual_seed(0)
    eqv = EquivariantKPConv(3, 4, radius=0.5, num_rotations=1)
    plain = KPConv(3, 4, radius=0.5)
    plain.load_state_dict(eqv.state_dict())
    rel, gen = _neighbourhood()
    feats = torch.randn(2, 6, 9, 3, generator=gen)
    mask = torch.rand(2, 6, 9, generator=gen) > 0.2
    assert torch.equal(eqv(rel, feats.unsqueeze(-3), mask)[..., 0], plain(rel, feats, mask))


def test_gradients_are_finite_with_points_on_kernel_points():
    conv = KPConv(1, 2, radius=0.5)
    rel = torch.zeros(1, 1, 2, 3, requires_grad=True)
    conv(rel, torch.ones(1, 1, 2, 1)).sum().backward()
    assert torch.isfinite(rel.grad).all()


def test_kpconv_rejects_bad_input():
    conv = EquivariantKPConv(3, 4, radius=0.5, num_rotations=4)
    rel = torch.zeros(1, 2, 5, 3)
    with pytest.raises(ValueError, match="3 input feature channels"):
        conv(rel, torch.zeros(1, 2, 4, 5, 2))
    with pytest.raises(ValueError, match="branch-major features"):
        conv(rel, torch.zeros(1, 2, 2, 5, 3))
    with pytest.raises(ValueError, match="disagree"):
        KPConv(3, 4, 0.5)(rel, torch.zeros(1, 2, 6, 3))
    with pytest.raises(ValueError, match="radius"):
        KPConv(3, 4, 0.0)


@pytest.mark.parametrize("g,closed", [(1, True), (2, True), (4, True), (6, True), (8, False)])
def test_disposition_is_closed_under_the_group_where_the_count_allows(g, closed):
    from eon.nn.kpconv import kernel_permutation

    kp = kernel_point_disposition(0.5, 15, g)
    assert kp.shape == (15, 3) and torch.equal(kp[0], torch.zeros(3))
    assert torch.allclose(kp[1:].norm(dim=-1), torch.full((14,), 0.66 * 0.5))
    sigma = kernel_permutation(kp, g)
    assert (sigma is not None) == closed
    if closed:
        for k in range(g):  # g . p_j = p_sigma[g, j]
            torch.testing.assert_close(rotate_points_by_element(kp, k, g), kp[sigma[k]], atol=1e-6, rtol=0)


def test_c4_lift_and_layer_are_bitwise_equivariant():
    torch.manual_seed(0)
    conv = EquivariantKPConv(3, 4, radius=0.5, num_rotations=4)
    assert conv.sigma is not None  # the shared-influence path
    rel, gen = _neighbourhood()
    feats = torch.randn(2, 6, 4, 9, 3, generator=gen)
    plain_feats = torch.randn(2, 6, 9, 3, generator=gen)
    out, lifted = conv(rel, feats), conv(rel, plain_feats)
    for m in range(1, 4):
        assert torch.equal(conv(_rotate(rel, m, 4), torch.roll(feats, m, -3)), torch.roll(out, m, -1))
        assert torch.equal(conv(_rotate(rel, m, 4), plain_feats), torch.roll(lifted, m, -1))


def test_checkpoint_with_another_disposition_is_refused():
    conv = EquivariantKPConv(3, 4, radius=0.5, num_rotations=4)
    state = conv.state_dict()
    state["kernel_points"] = kernel_point_disposition(0.5, 15)  # the spiral of older checkpoints
    with pytest.raises(RuntimeError, match="kernel disposition"):
        conv.load_state_dict(state)
