import pytest
import torch

from eon.geometry.group import rotate_points_by_element
from eon.nn.backbones import KPConvBackbone, PointNet2Backbone, count_parameters
from eon.nn.kpconv import KPConv
from eon.nn.pointnet2 import FeaturePropagation, SetAbstraction
from eon.ops import ball_query, gather

KP_SMALL = dict(
    npoints=(256, 128, 64, 32), radii=(0.3, 0.5, 0.8, 1.2), nsamples=(16, 12, 8, 8), channels=(8, 8, 16, 16),
    fp_channels=16, num_seeds=128,
)
PN_SMALL = dict(
    npoints=(256, 128, 64, 32), radii=(0.3, 0.5, 0.8, 1.2), nsamples=(16, 12, 8, 8),
    sa_channels=((8, 8), (16, 16), (16, 16), (16, 16)), fp_channels=((16,), (16,)),
)


def _rel(a, b):
    return ((a - b).abs().max() / b.abs().max().clamp_min(1e-12)).item()


def _scene(b=2, p=1024, seed=0):
    gen = torch.Generator().manual_seed(seed)
    xyz = torch.rand(b, p, 3, generator=gen) * torch.tensor([3.0, 3.0, 1.0]) - torch.tensor([1.5, 1.5, 0.0])
    return xyz, xyz[..., 2:].clone()  # feature: height above the floor


def _build(kind, g, **overrides):
    torch.manual_seed(0)
    if kind == "kpconv":
        return KPConvBackbone(1, num_rotations=g, **{**KP_SMALL, **overrides})
    return PointNet2Backbone(1, num_rotations=g, **{**PN_SMALL, **overrides})


def _randomise_running_stats(net):
    gen = torch.Generator().manual_seed(3)
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm1d):
            m.running_mean.copy_(torch.rand(m.num_features, generator=gen) - 0.5)
            m.running_var.copy_(torch.rand(m.num_features, generator=gen) + 0.5)


@pytest.mark.parametrize("kind", ["kpconv", "pointnet2"])
@pytest.mark.parametrize("g", [4, 2])
@pytest.mark.parametrize("train", [False, True])
def test_backbone_is_equivariant(kind, g, train):
    net = _build(kind, g).train(train)
    _randomise_running_stats(net)
    xyz, height = _scene()
    seed_xyz, seed_f, seed_index = net(xyz, height)
    assert seed_xyz.shape == (2, 128, 3) and seed_f.shape == (2, 128, 16, g) and seed_index.dtype == torch.long
    assert torch.equal(seed_xyz, torch.gather(xyz, 1, seed_index.unsqueeze(-1).expand(-1, -1, 3)))
    for m in range(1, g):
        r_xyz, r_f, r_index = net(rotate_points_by_element(xyz, m, g), height)
        assert torch.equal(r_index, seed_index)
        assert torch.equal(r_xyz, rotate_points_by_element(seed_xyz, m, g))
        if train:
            # batch statistics are sums whose order a roll changes: float noise through ~10 batch
            # norms, measured up to 1.05e-5 (PointNet++, C_2, one thread); a broken layer gives O(1)
            assert _rel(r_f, torch.roll(seed_f, m, -1)) < 5e-5
        else:
            assert torch.equal(r_f, torch.roll(seed_f, m, -1))


def test_kpconv_backbone_c8_on_a_cloud_without_boundary_flips():
    # 45 degrees is not exact in float32; this cloud has no point within rounding of a ball
    # boundary or an FPS near-tie, so the indices agree and features match to rounding.
    net = _build("kpconv", 8).eval()
    _randomise_running_stats(net)
    xyz, height = _scene(b=1, p=512, seed=1)
    _, seed_f, seed_index = net(xyz, height)
    _, r_f, r_index = net(rotate_points_by_element(xyz, 1, 8), height)
    assert torch.equal(r_index, seed_index)
    assert _rel(r_f, torch.roll(seed_f, 1, -1)) < 1e-4


@pytest.mark.parametrize("kind", ["kpconv", "pointnet2"])
def test_plain_backbone_is_not_equivariant(kind):
    net = _build(kind, 1).eval()
    xyz, height = _scene()
    _, seed_f, seed_index = net(xyz, height)
    assert seed_f.shape[-1] == 1
    _, r_f, r_index = net(rotate_points_by_element(xyz, 1, 4), height)
    assert torch.equal(r_index, seed_index)  # same points, different features
    assert _rel(r_f, seed_f) > 1e-2


def test_one_rotation_pointnet2_equals_plain_layers_exactly():
    net = _build("pointnet2", 1).train()
    plain_sa = [SetAbstraction(l.npoint, l.radius, l.nsample, l.in_channels, l.mlp.channels[1:]) for l in net.sa_layers]
    plain_fp = [FeaturePropagation(l.in_channels, l.skip_channels, l.mlp.channels[1:]) for l in net.fp_layers]
    for plain, eqv in zip(plain_sa + plain_fp, list(net.sa_layers) + list(net.fp_layers)):
        plain.load_state_dict(eqv.state_dict())  # strict: N=1 adds no parameters
        plain.train()
    xyz, height = _scene()
    _, seed_f, seed_index = net(xyz, height)
    levels = [(xyz, height)]
    for sa in plain_sa:
        new_xyz, f, _ = sa(*levels[-1])
        levels.append((new_xyz, f))
    cur_xyz, cur_f = levels[-1]
    for i, fp in enumerate(plain_fp):
        target_xyz, skip = levels[-2 - i]
        cur_f, cur_xyz = fp(target_xyz, cur_xyz, cur_f, skip), target_xyz
    assert torch.equal(seed_f[..., 0], cur_f)


def test_one_rotation_kpconv_backbone_equals_plain_kpconv_chain():
    net = _build("kpconv", 1).eval()
    _randomise_running_stats(net)
    xyz, height = _scene()
    levels = net.encode(xyz, height)
    for layer, (prev, level) in zip(net.sa_layers, zip(levels[:-1], levels[1:])):
        # recompute each SA level with a plain KPConv holding the same weights
        plain = KPConv(layer.block.conv.in_channels, layer.block.conv.out_channels, layer.radius)
        plain.load_state_dict(layer.block.conv.state_dict())
        idx, count = ball_query(prev.xyz, level.xyz, layer.radius, layer.nsample)
        rel = gather(prev.xyz, idx) - level.xyz.unsqueeze(2)
        f = prev.features if prev.features.dim() == 3 else prev.features[..., 0]
        mask = torch.arange(layer.nsample) < count.unsqueeze(-1)
        out = plain(rel, gather(f, idx), mask)
        out = layer.block.activation(layer.block.norm(out.reshape(-1, out.shape[-1]))).reshape(out.shape)
        assert torch.equal(out, level.features[..., 0])


@pytest.mark.parametrize("kind", ["kpconv", "pointnet2"])
def test_encode_decode_split(kind):
    net = _build(kind, 4).eval()
    xyz, height = _scene(b=1)
    levels = net.encode(xyz, height)
    assert [lv.xyz.shape[1] for lv in levels] == [1024, 256, 128, 64, 32]
    assert [lv.features.shape[-1] for lv in levels[1:]] == [4, 4, 4, 4]
    partial = net.decode(levels, 1)
    assert partial.xyz.shape[1] == 64 and partial.features.shape == (1, 64, 16, 4)
    full = net.decode(levels)
    seed_xyz, seed_f, seed_index = net(xyz, height)
    assert torch.equal(full.features, seed_f) and torch.equal(full.index, seed_index)
    assert torch.equal(net.decode(levels, 0).features, levels[-1].features)
    rest = net.decode(levels, start_layer=1, current=partial)
    assert torch.equal(rest.features, seed_f)  # split runs compose to the full decoder
    with pytest.raises(ValueError, match="out of range"):
        net.decode(levels, 3)
    with pytest.raises(ValueError, match="needs the current level"):
        net.decode(levels, start_layer=1)


def test_backward_gives_finite_gradients():
    net = _build("kpconv", 4).train()
    xyz, height = _scene(b=1, p=512)
    _, f, _ = net(xyz, height)
    f.square().mean().backward()
    grads = [p.grad for p in net.parameters()]
    assert all(gr is not None and torch.isfinite(gr).all() for gr in grads)


def test_kpconv_backbone_without_input_features_uses_a_constant():
    net = KPConvBackbone(0, num_rotations=4, **KP_SMALL).eval()
    xyz, _ = _scene(b=1, p=512)
    _, f, _ = net(xyz, None)
    _, r_f, _ = net(rotate_points_by_element(xyz, 3, 4), None)
    assert _rel(r_f, torch.roll(f, 3, -1)) < 1e-5


def _mlp_params(channels):
    return sum(a * b + 2 * b for a, b in zip(channels[:-1], channels[1:]))


def test_full_size_parameter_counts():
    counts = {}
    for g in (1, 4):
        counts[f"kpconv N={g}"] = count_parameters(KPConvBackbone(1, num_rotations=g))
        counts[f"pointnet2 N={g}"] = count_parameters(PointNet2Backbone(1, num_rotations=g))
    print("backbone parameters:", counts)
    # KPConv: 15 x Cin x Cout kernels + BN, as in the paper's table; N=4 adds a 3-tap group conv + BN
    kp_layers = [(1, 32), (32, 32), (32, 64), (64, 64), (64, 64), (64, 128), (192, 64), (128, 64), (128, 64), (96, 64)]
    kp_plain = sum(15 * a * b + 2 * b for a, b in kp_layers)
    assert counts["kpconv N=1"] == kp_plain
    assert counts["kpconv N=4"] == kp_plain + sum(3 * b * b + 2 * b for _, b in kp_layers)
    pn_mlps = [[4, 64, 64, 128], [131, 128, 128, 256], [259, 128, 128, 256], [259, 128, 128, 256], [512, 256, 256], [512, 256, 256]]
    pn_plain = sum(_mlp_params(c) for c in pn_mlps)
    assert counts["pointnet2 N=1"] == pn_plain
    assert counts["pointnet2 N=4"] == pn_plain + sum(3 * c[-1] ** 2 + 2 * c[-1] for c in pn_mlps)


def test_backbones_reject_bad_input():
    net = _build("kpconv", 4)
    xyz, height = _scene(b=1, p=512)
    with pytest.raises(ValueError, match="built for 1 input feature channels, got 3"):
        net(xyz, torch.zeros(1, 512, 3))
    with pytest.raises(ValueError, match="got 0"):
        net(xyz, None)
    bad = xyz.clone()
    bad[0, 5, 1] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        net(bad, height)
    with pytest.raises(ValueError, match="fewer than the 256"):
        net(xyz[:, :100], height[:, :100])
    with pytest.raises(ValueError, match="empty"):
        net(xyz[:, :0], height[:, :0])
    with pytest.raises(ValueError, match=r"xyz must be \[B,P,3\]"):
        net(xyz[..., :2], height)
    with pytest.raises(ValueError, match="num_seeds=100"):
        KPConvBackbone(1, **{**KP_SMALL, "num_seeds": 100})
    with pytest.raises(ValueError, match="equal, non-zero length"):
        KPConvBackbone(1, **{**KP_SMALL, "radii": (0.3, 0.5)})


# PointRCNN's shape: multi-scale grouping in SA1 and FP layers back to every input point
PN_MSG = dict(
    npoints=(256, 64), radii=((0.2, 0.4), 0.8), nsamples=((8, 16), 8),
    sa_channels=(((8,), (8, 8)), (16,)), fp_channels=((16,), (8,)),
)


@pytest.mark.parametrize("g", [4, 2])
@pytest.mark.parametrize("train", [False, True])
def test_multi_scale_backbone_to_every_point_is_equivariant(g, train):
    torch.manual_seed(0)
    net = PointNet2Backbone(1, num_rotations=g, **PN_MSG).train(train)
    _randomise_running_stats(net)
    xyz, height = _scene()
    seed_xyz, seed_f, seed_index = net(xyz, height)
    assert torch.equal(seed_xyz, xyz) and torch.equal(seed_index, torch.arange(1024).expand(2, -1))
    assert seed_f.shape == (2, 1024, 8, g) and net.sa_layers[0].out_channels == 16
    for m in range(1, g):
        _, r_f, _ = net(rotate_points_by_element(xyz, m, g), height)
        assert _rel(r_f, torch.roll(seed_f, m, -1)) < 1e-5


def test_multi_scale_layer_equals_single_scale_layers_on_the_same_centres():
    torch.manual_seed(0)
    net = PointNet2Backbone(1, num_rotations=1, **PN_MSG).eval()
    msg = net.sa_layers[0]
    xyz, height = _scene(b=1)
    new_xyz, features, index = msg(xyz, height)
    fine = SetAbstraction(256, 0.2, 8, 1, (8,))
    coarse = SetAbstraction(256, 0.4, 16, 1, (8, 8))
    fine.mlp.load_state_dict(msg.scales[0].mlp.state_dict())
    coarse.mlp.load_state_dict(msg.scales[1].mlp.state_dict())
    fine.eval(), coarse.eval()
    fine_xyz, fine_f, fine_index = fine(xyz, height)  # runs its own FPS: the same centres
    assert torch.equal(fine_index, index) and torch.equal(fine_xyz, new_xyz)
    expected = torch.cat([fine_f, coarse(xyz, height, index)[1]], dim=-1)
    assert torch.allclose(features[..., 0] if features.dim() == 4 else features, expected, atol=1e-6)


def test_multi_scale_settings_are_validated():
    with pytest.raises(ValueError, match="SA layer 1: multi-scale grouping needs one nsample and one MLP per radius"):
        PointNet2Backbone(1, **{**PN_MSG, "nsamples": ((8,), 8)})
    with pytest.raises(ValueError, match="SA layer 2: one radius needs one nsample and one MLP"):
        PointNet2Backbone(1, **{**PN_MSG, "nsamples": ((8, 16), (8, 8))})
    with pytest.raises(ValueError, match="3 FP layers need at least as many SA layers"):
        PointNet2Backbone(1, **{**PN_MSG, "fp_channels": ((8,), (8,), (8,))})
