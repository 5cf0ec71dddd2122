import pytest
import torch
from torch import nn

from eon.train.schedules import bn_momentum, set_bn_momentum, set_lr, step_lr


def test_step_lr_authors_recipe():
    expected = {0: 1e-3, 79: 1e-3, 80: 1e-4, 119: 1e-4, 120: 1e-5, 159: 1e-5, 160: 1e-6, 179: 1e-6}
    for epoch, lr in expected.items():
        assert step_lr(epoch) == pytest.approx(lr, rel=1e-12), epoch


def test_step_lr_custom():
    assert step_lr(4, base_lr=0.5, decay_epochs=(2, 4), decay=0.5) == 0.125
    assert step_lr(3, base_lr=0.5, decay_epochs=(), decay=0.5) == 0.5


def test_bn_momentum_halves_every_20_epochs_down_to_the_floor():
    assert [bn_momentum(e) for e in (0, 19, 20, 39, 40, 60, 80)] == [0.5, 0.5, 0.25, 0.25, 0.125, 0.0625, 0.03125]
    assert bn_momentum(160) == pytest.approx(0.5 * 0.5**8)  # 0.00195
    assert bn_momentum(180) == 0.001  # 0.5 * 0.5**9 = 0.00098 < floor
    assert bn_momentum(10_000) == 0.001


def test_set_bn_momentum_sets_torch_momentum_directly():
    model = nn.Sequential(nn.Conv1d(3, 4, 1), nn.BatchNorm1d(4), nn.Sequential(nn.BatchNorm2d(2)), nn.ReLU())
    assert set_bn_momentum(model, 0.125) == 2
    assert model[1].momentum == 0.125 and model[2][0].momentum == 0.125
    # torch convention: running = (1 - m) * running + m * batch_mean
    bn = nn.BatchNorm1d(1)
    set_bn_momentum(bn, 0.25)
    bn(torch.full((4, 1), 8.0) + torch.tensor([[1.0], [-1.0], [1.0], [-1.0]]))
    assert bn.running_mean.item() == pytest.approx(0.25 * 8.0)


def test_set_lr_all_groups():
    params = [nn.Parameter(torch.zeros(1)), nn.Parameter(torch.zeros(1))]
    opt = torch.optim.Adam([{"params": params[:1]}, {"params": params[1:]}], lr=1.0)
    set_lr(opt, 0.01)
    assert [g["lr"] for g in opt.param_groups] == [0.01, 0.01]
