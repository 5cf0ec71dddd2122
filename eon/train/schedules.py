"""The authors' training schedules: step learning rate and batch-norm momentum, both per epoch.

Both are plain functions of the epoch, so a resumed run recomputes them from the checkpointed
epoch and needs no scheduler state.
"""

from __future__ import annotations

from collections.abc import Sequence

from torch import nn


def step_lr(epoch: int, base_lr: float = 1e-3, decay_epochs: Sequence[int] = (80, 120, 160),
            decay: float = 0.1) -> float:
    """Learning rate of ``epoch`` (0-based): ``base_lr * decay**(number of decay epochs <= epoch)``.

    With the defaults: 1e-3 for epochs 0-79, 1e-4 for 80-119, 1e-5 for 120-159, 1e-6 from 160.
    """
    return base_lr * decay ** sum(1 for e in decay_epochs if epoch >= e)


def bn_momentum(epoch: int, init: float = 0.5, rate: float = 0.5, step: int = 20,
                floor: float = 0.001) -> float:
    """PyTorch batch-norm momentum of ``epoch``: ``max(init * rate**(epoch // step), floor)``.

    This is PyTorch's convention (running = (1 - m) * running + m * batch), which is
    ``1 - `` the TensorFlow-style decay. Like VoteNet's BNMomentumScheduler we set the PyTorch
    ``.momentum`` directly to this value: 0.5 at the start (running statistics follow the
    batches quickly), halving every 20 epochs down to 0.001 (they become nearly frozen).
    """
    return max(init * rate ** (epoch // step), floor)


def set_bn_momentum(model: nn.Module, momentum: float) -> int:
    """Set ``.momentum`` of every batch-norm layer in ``model`` (SyncBatchNorm included).

    Returns how many layers were set.
    """
    count = 0
    for module in model.modules():
        if isinstance(module, nn.modules.batchnorm._BatchNorm):
            module.momentum = momentum
            count += 1
    return count


def set_lr(optimizer, lr: float) -> None:
    """Set the learning rate of every parameter group of ``optimizer`` (times the group's
    ``lr_scale`` where it has one: `eon.train.trainer.build_optimizer`'s decoder group)."""
    for group in optimizer.param_groups:
        group["lr"] = lr * group.get("lr_scale", 1.0)
