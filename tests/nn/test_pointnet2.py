import pytest
import torch

from eon.geometry.group import rotate_points_by_element
from eon.nn.pointnet2 import (
    EquivariantFeaturePropagation,
    EquivariantSetAbstraction,
    FeaturePropagation,
    SetAbstraction,
)


def _rel(a, b):
    return ((a - b).abs().max() / b.abs().max().clamp_min(1e-12)).item()


def _cloud(b=2, p=256, seed=0):
    gen = torch.Generator().manual_seed(seed)
    xyz = torch.rand(b, p, 3, generator=gen) * torch.tensor([2.0, 2.0, 1.0]) - torch.tensor([1.0, 1.0, 0.0])
    return xyz, gen


def _set_running_stats(module):
    gen = torch.Generator().manual_seed(5)
    for m in module.modules():
        if isinstance(m, torch.nn.BatchNorm1d):
            m.running_mean.copy_(torch.rand(m.num_features, generator=gen) - 0.5)
            m.running_var.copy_(torch.rand(m.num_features, generator=gen) + 0.5)


@pytest.mark.parametrize("g,tol", [(4, 1e-5), (2, 1e-5), (8, 1e-4), (6, 1e-4)])
@pytest.mark.parametrize("train", [False, True])
def test_equivariant_sa_rolls_with_rotation(g, tol, train):
    torch.manual_seed(0)
    sa = EquivariantSetAbstraction(32, 0.4, 16, 3, [8, 16], num_rotations=g).train(train)
    _set_running_stats(sa)
    xyz, gen = _cloud()
    feats = torch.randn(2, 256, 3, g, generator=gen)
    new_xyz, out, index = sa(xyz, feats)
    assert out.shape == (2, 32, 16, g) and index.shape == (2, 32)
    for m in range(1, g):
        r_xyz, r_out, r_index = sa(rotate_points_by_element(xyz, m, g), torch.roll(feats, m, -1))
        assert torch.equal(r_index, index)  # this cloud has no ball-boundary or FPS near-ties
        assert torch.allclose(r_xyz, rotate_points_by_element(new_xyz, m, g), atol=1e-6)
        assert _rel(r_out, torch.roll(out, m, -1)) < tol


def test_equivariant_sa_lifts_plain_features():
    torch.manual_seed(0)
    sa = EquivariantSetAbstraction(32, 0.4, 16, 1, [8, 16], num_rotations=4).eval()
    xyz, gen = _cloud()
    height = xyz[..., 2:]
    _, out, _ = sa(xyz, height)
    _, r_out, _ = sa(rotate_points_by_element(xyz, 1, 4), height)
    assert _rel(r_out, torch.roll(out, 1, -1)) < 1e-5
    assert _rel(out[..., 1], out[..., 0]) > 1e-2


def test_plain_sa_matches_per_centre_loop_and_is_not_equivariant():
    torch.manual_seed(0)
    sa = SetAbstraction(8, 0.5, 6, 2, [4, 5]).eval()
    _set_running_stats(sa)
    xyz, gen = _cloud(b=1, p=64)
    feats = torch.randn(1, 64, 2, generator=gen)
    new_xyz, out, index = sa(xyz, feats)
    for s in range(8):
        centre = xyz[0, index[0, s]]
        d2 = ((xyz[0] - centre) ** 2).sum(-1)
        members = torch.nonzero(d2 < 0.25).flatten()[:6]
        x = torch.cat([(xyz[0, members] - centre) / 0.5, feats[0, members]], dim=-1)
        for lin, bn in zip(sa.mlp.linears, sa.mlp.norms):
            x = torch.relu((x @ lin.weight.T - bn.running_mean) / torch.sqrt(bn.running_var + bn.eps) * bn.weight + bn.bias)
        assert torch.allclose(out[0, s], x.max(0).values, atol=1e-5)
    _, r_out, _ = sa(rotate_points_by_element(xyz, 1, 4), feats)
    assert _rel(r_out, out) > 1e-2


def test_one_rotation_equals_plain_exactly():
    torch.manual_seed(0)
    eqv = EquivariantSetAbstraction(32, 0.4, 16, 3, [8, 16], num_rotations=1)
    plain = SetAbstraction(32, 0.4, 16, 3, [8, 16])
    plain.load_state_dict(eqv.state_dict())
    eqv_fp = EquivariantFeaturePropagation(16, 3, [8], num_rotations=1)
    plain_fp = FeaturePropagation(16, 3, [8])
    plain_fp.load_state_dict(eqv_fp.state_dict())
    xyz, gen = _cloud()
    feats = torch.randn(2, 256, 3, generator=gen)
    a = eqv(xyz, feats.unsqueeze(-1))
    b = plain(xyz, feats)
    assert torch.equal(a[1][..., 0], b[1]) and torch.equal(a[2], b[2])
    up = eqv_fp(xyz, a[0], a[1], feats.unsqueeze(-1))
    assert torch.equal(up[..., 0], plain_fp(xyz, b[0], b[1], feats))


@pytest.mark.parametrize("g,tol", [(4, 1e-5), (2, 1e-5), (6, 1e-4)])
@pytest.mark.parametrize("train", [False, True])
def test_equivariant_fp_rolls_with_rotation(g, tol, train):
    torch.manual_seed(0)
    fp = EquivariantFeaturePropagation(6, 3, [8, 8], num_rotations=g).train(train)
    _set_running_stats(fp)
    xyz, gen = _cloud()
    known_xyz = xyz[:, :40]
    known = torch.randn(2, 40, 6, g, generator=gen)
    skip = torch.randn(2, 256, 3, g, generator=gen)
    out = fp(xyz, known_xyz, known, skip)
    assert out.shape == (2, 256, 8, g)
    for m in range(1, g):
        rot = lambda p: rotate_points_by_element(p, m, g)  # noqa: E731
        r_out = fp(rot(xyz), rot(known_xyz), torch.roll(known, m, -1), torch.roll(skip, m, -1))
        assert _rel(r_out, torch.roll(out, m, -1)) < tol


def test_layers_reject_bad_channels():
    xyz, _ = _cloud()
    sa = EquivariantSetAbstraction(32, 0.4, 16, 3, [8], num_rotations=4)
    with pytest.raises(ValueError, match="expects 3 feature channels, got 2"):
        sa(xyz, torch.zeros(2, 256, 2, 4))
    with pytest.raises(ValueError, match="expects 3 feature channels, got 0"):
        sa(xyz, None)
    with pytest.raises(ValueError, match=r"\[B,N,C,4\]"):
        sa(xyz, torch.zeros(2, 256, 3, 2))
    with pytest.raises(ValueError, match="cannot sample 32 points"):
        sa(xyz[:, :10], torch.zeros(2, 10, 3, 4))
    fp = EquivariantFeaturePropagation(6, 3, [8], num_rotations=4)
    with pytest.raises(ValueError, match="skip channels"):
        fp(xyz, xyz[:, :10], torch.zeros(2, 10, 6, 4), torch.zeros(2, 256, 2, 4))
