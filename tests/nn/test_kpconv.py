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


@pytest.mark.parametrize("impl,channels", [("dense", 3), ("sparse", 3), ("sparse", 35)])
def test_c4_lift_and_layer_are_bitwise_equivariant(impl, channels):
    torch.manual_seed(0)
    conv = EquivariantKPConv(channels, 4, radius=0.5, num_rotations=4, impl=impl)
    assert conv.sigma is not None  # the shared-influence path
    rel, gen = _neighbourhood(n=16)
    feats = torch.randn(2, 6, 4, 16, channels, generator=gen)
    plain_feats = torch.randn(2, 6, 16, channels, generator=gen)
    mask = torch.rand(2, 6, 16, generator=gen) > 0.2
    out, lifted = conv(rel, feats, mask), conv(rel, plain_feats, mask)
    for m in range(1, 4):
        assert torch.equal(conv(_rotate(rel, m, 4), torch.roll(feats, m, -3), mask), torch.roll(out, m, -1))
        assert torch.equal(conv(_rotate(rel, m, 4), plain_feats, mask), torch.roll(lifted, m, -1))


def test_checkpoint_with_another_disposition_is_refused():
    conv = EquivariantKPConv(3, 4, radius=0.5, num_rotations=4)
    state = conv.state_dict()
    state["kernel_points"] = kernel_point_disposition(0.5, 15)  # the spiral of older checkpoints
    with pytest.raises(RuntimeError, match="kernel disposition"):
        conv.load_state_dict(state)


def _sparse_pair(g, cin=3, cout=4):
    """A dense layer (plain KPConv for g=None) and the sparse one with its weights."""
    torch.manual_seed(0)
    make = (lambda impl: KPConv(cin, cout, 0.5, impl=impl)) if g is None else (
        lambda impl: EquivariantKPConv(cin, cout, 0.5, num_rotations=g, impl=impl))
    dense, sparse = make("dense"), make("sparse")
    sparse.load_state_dict(dense.state_dict())
    return dense, sparse


def _hard_neighbourhood(n=9, dtype=torch.float32):
    """Centres 0-5 random; 6 has no neighbour within any kernel extent (all-zero influence);
    7 has an empty valid mask; some neighbours are masked out."""
    rel, gen = _neighbourhood(b=1, s=8, n=n)
    rel[0, 6] = torch.tensor([0.1, 0.1, 0.0]) * torch.arange(1, n + 1).unsqueeze(1) + 1.0  # far from every kernel point
    mask = torch.rand(1, 8, n, generator=gen) > 0.25
    mask[0, 7] = False
    return rel.to(dtype), mask, gen


@pytest.mark.parametrize("g,lifted", [(None, True), (1, False), (4, True), (4, False), (8, True), (8, False)])
def test_sparse_matches_dense_with_gradients(g, lifted):
    dense, sparse = _sparse_pair(g)
    rel, mask, gen = _hard_neighbourhood()
    branches = () if lifted else (g,)
    feats = torch.randn(1, 8, *branches, 9, 3, generator=gen)
    outs, grads = [], []
    for conv in (dense, sparse):
        r, f = rel.clone().requires_grad_(True), feats.clone().requires_grad_(True)
        out = conv(r, f, mask)
        out.backward(torch.randn(out.shape, generator=torch.Generator().manual_seed(1)))
        outs.append(out)
        grads.append((f.grad, conv.weight.grad, r.grad))
    torch.testing.assert_close(outs[1], outs[0], rtol=1e-5, atol=1e-6)
    assert outs[0].abs().max() > 0.1 and outs[0][0, 6:].abs().max() == 0 == outs[1][0, 6:].abs().max()
    for a, b in zip(grads[1], grads[0]):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    assert grads[1][2].abs().max() > 0  # the influence is differentiated too


def test_sparse_all_zero_influence_and_empty_masks():
    dense, sparse = _sparse_pair(4)
    rel = torch.full((2, 3, 5, 3), 10.0)  # no neighbour within any kernel extent
    feats = torch.randn(2, 3, 4, 5, 3, requires_grad=True)
    out = sparse(rel, feats)
    assert out.shape == (2, 3, 4, 4) and torch.equal(out, torch.zeros_like(out))
    out.sum().backward()
    assert torch.equal(feats.grad, torch.zeros_like(feats)) and torch.equal(sparse.weight.grad, torch.zeros(15, 3, 4))
    rel, _ = _neighbourhood(b=2, s=3, n=5)
    empty = torch.zeros(2, 3, 5, dtype=torch.bool)
    assert torch.equal(sparse(rel, feats, empty), dense(rel, feats, empty))
    assert sparse(rel[:, :0], feats[:, :0]).shape == (2, 0, 4, 4)


@pytest.mark.parametrize("g,lifted", [(None, True), (4, True), (4, False), (8, False)])
def test_sparse_gradcheck(g, lifted):
    _, conv = _sparse_pair(g, cin=2, cout=3)
    conv = conv.double()
    rel, mask, gen = _hard_neighbourhood(n=5, dtype=torch.float64)
    rel = rel[:, 4:].clone().requires_grad_(True)
    branches = () if lifted else (g,)
    feats = torch.randn(1, 4, *branches, 5, 2, generator=gen, dtype=torch.float64, requires_grad=True)
    weight = conv.weight.detach().clone().requires_grad_(True)

    def run(r, f, w):
        return torch.func.functional_call(conv, {"weight": w}, (r, f, mask[:, 4:]))

    assert torch.autograd.gradcheck(run, (rel, feats, weight))


def test_impl_is_validated_and_leaves_the_state_dict_alone():
    for make in (lambda impl: KPConv(3, 4, 0.5, impl=impl), lambda impl: EquivariantKPConv(3, 4, 0.5, 4, impl=impl)):
        with pytest.raises(ValueError, match="impl must be one of 'dense', 'sparse', got 'spares'"):
            make("spares")
        dense, sparse = make("dense").state_dict(), make("sparse").state_dict()
        assert list(dense) == list(sparse) and all(torch.equal(dense[k], sparse[k]) for k in dense if k != "weight")
    from eon.config import ConfigError
    from eon.experiment import load_experiment
    from eon.nn.backbones import KPConvBackbone

    with pytest.raises(ValueError, match="impl must be one of"):
        KPConvBackbone(1, npoints=(64,), radii=(0.5,), nsamples=(8,), channels=(8,), num_seeds=64, impl="spares")
    with pytest.raises(ConfigError, match="'model.kpconv.impl' must be one of 'dense', 'sparse', got 'spares'"):
        load_experiment("procedural_eon_votenet", ["model.kpconv.impl=spares"])


@pytest.mark.parametrize("name", ["procedural_eon_votenet", "procedural_votenet"])
def test_sparse_backbone_from_config_matches_dense(name):
    from eon.models.votenet.graph import build_backbone
    from eon.experiment import load_experiment
    from tests.detectors.tiny import TINY_OVERRIDES

    built = {}
    for impl in ("dense", "sparse"):
        config = load_experiment(name, [*TINY_OVERRIDES, f"model.kpconv.impl={impl}"])
        assert config.model.kpconv.impl == impl
        built[impl] = build_backbone(config.model).eval()
    assert all(m.impl == "sparse" for m in built["sparse"].modules() if isinstance(m, KPConv))
    built["sparse"].load_state_dict(built["dense"].state_dict())
    gen = torch.Generator().manual_seed(0)
    xyz = torch.rand(2, 1024, 3, generator=gen) * torch.tensor([3.0, 3.0, 1.0])
    dense, sparse = built["dense"](xyz, xyz[..., 2:]), built["sparse"](xyz, xyz[..., 2:])
    assert torch.equal(sparse[0], dense[0]) and torch.equal(sparse[2], dense[2])  # the same seeds
    torch.testing.assert_close(sparse[1], dense[1], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_compiled_and_torch_sparse_sums_agree_with_gradients(dtype):
    """The CPU path (numba, `_CompiledKernelSum`) and the any-device path (`_triple_kernel_sum`,
    what CUDA runs) give the same sums and gradients."""
    from eon.nn.kpconv import _CompiledKernelSum, _triple_kernel_sum

    gen = torch.Generator().manual_seed(3)
    m, k, n, g, c = 7, 15, 9, 4, 5
    influence = torch.rand(m, k, n, generator=gen, dtype=dtype).sub(0.8).clamp_min(0.0).requires_grad_()
    features = torch.randn(m, g, n, c, generator=gen, dtype=dtype).requires_grad_()
    order = torch.stack([torch.randperm(k, generator=gen) for _ in range(g)])
    grad = torch.randn(m, g, k, c, generator=gen, dtype=dtype)
    results = []
    for fn in (lambda: _CompiledKernelSum.apply(influence, features, order),
               lambda: _triple_kernel_sum(influence.reshape(-1), features.reshape(-1, c), order, k, n).view(m, g, k, c)):
        out = fn()
        d_influence, d_features = torch.autograd.grad(out, (influence, features), grad)
        results.append((out, d_influence * (influence > 0), d_features))
    for a, b in zip(*results):
        torch.testing.assert_close(a, b)
    reference = torch.einsum("mgkn,mgnc->mgkc", influence.detach()[:, order], features.detach())
    torch.testing.assert_close(results[0][0], reference)
