import pytest
import torch

from eon.nn.group_conv import GroupConv, GroupMixBlock


def _rel(a, b):
    return ((a - b).abs().max() / b.abs().max().clamp_min(1e-12)).item()


@pytest.mark.parametrize("g", [2, 3, 4, 8])
def test_group_conv_matches_explicit_circular_sum(g):
    torch.manual_seed(0)
    conv = GroupConv(3, 5, g)
    x = torch.randn(2, 7, 3, g)
    w, b = conv.conv.weight, conv.conv.bias  # [5,3,3], [5]
    ref = torch.zeros(2, 7, 5, g)
    for k in range(g):
        for j in range(3):
            ref[..., k] += x[..., (k + j - 1) % g] @ w[:, :, j].T
        ref[..., k] += b
    assert _rel(conv(x), ref) < 1e-6


@pytest.mark.parametrize("g", [1, 2, 4, 6])
def test_group_conv_matches_a_circular_conv1d_with_its_weights(g):
    # GroupConv computes the circular Conv1d as matmuls; the convolution is the reference
    torch.manual_seed(3)
    conv = GroupConv(6, 5, g).double()
    x = torch.randn(4, 9, 6, g, dtype=torch.float64, requires_grad=True)
    out = conv(x)
    ref = conv.conv(x.reshape(-1, 6, g)).reshape(4, 9, 5, g)
    assert _rel(out, ref) < 1e-12
    grad = torch.randn_like(out)
    got = torch.autograd.grad(out, [x, conv.conv.weight, conv.conv.bias], grad)
    want = torch.autograd.grad(ref, [x, conv.conv.weight, conv.conv.bias], grad)
    assert all(_rel(a, b) < 1e-12 for a, b in zip(got, want))


@pytest.mark.parametrize("g", [2, 4, 8])
def test_group_conv_roll_is_bitwise_at_realistic_sizes(g):
    # float32, thousands of rows: a roll of the group axis must give exactly the rolled output
    torch.manual_seed(4)
    conv = GroupConv(64, 64, g, bias=False)
    x = torch.randn(3000, 64, g)
    out = conv(x)
    for m in range(1, g):
        assert torch.equal(conv(torch.roll(x, m, -1)), torch.roll(out, m, -1))


@pytest.mark.parametrize("g", [2, 4, 6])
@pytest.mark.parametrize("train", [False, True])
def test_group_mix_block_commutes_with_roll(g, train):
    torch.manual_seed(1)
    block = GroupMixBlock(4, g)
    block.train(train)
    if not train:
        block.norm.running_mean.uniform_(-1, 1)
        block.norm.running_var.uniform_(0.5, 2)
    x = torch.randn(3, 11, 4, g)
    out = block(x)
    for m in range(1, g):
        assert _rel(block(torch.roll(x, m, -1)), torch.roll(out, m, -1)) < 1e-5


def test_group_mix_is_identity_for_one_rotation():
    block = GroupMixBlock(4, 1)
    x = torch.randn(2, 5, 4, 1)
    assert sum(p.numel() for p in block.parameters()) == 0
    assert block(x) is x


def test_group_mix_breaks_a_non_equivariant_shift():
    # the mixing must actually couple neighbouring branches (a test that can fail)
    torch.manual_seed(2)
    conv = GroupConv(2, 2, 4, bias=False)
    x = torch.zeros(1, 2, 4)
    x[0, 0, 0] = 1.0
    out = conv(x)
    assert out[..., 1].abs().sum() > 0 and out[..., 3].abs().sum() > 0 and out[..., 2].abs().sum() == 0


def test_group_conv_rejects_wrong_shape():
    with pytest.raises(ValueError, match="GroupConv expects"):
        GroupConv(3, 5, 4)(torch.randn(2, 3, 5))
    with pytest.raises(ValueError, match="group axis"):
        GroupMixBlock(3, 4)(torch.randn(2, 3, 2))
