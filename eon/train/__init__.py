"""Training: the trainer (checkpoints, exact resume), the authors' schedules, torchrun DDP, and
experiment tracking through torchrl's loggers (`eon.train.tracking`, imported only when a run uses it)."""

from eon.train.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from eon.train.distributed import EpochSampler, launch, torchrun_command
from eon.train.schedules import bn_momentum, set_bn_momentum, step_lr
from eon.train.trainer import ModelWithLoss, TrainConfig, Trainer, derive_seed, seed_everything

__all__ = [
    "CheckpointError", "EpochSampler", "ModelWithLoss", "TrainConfig", "Trainer", "bn_momentum",
    "derive_seed", "launch", "load_checkpoint", "save_checkpoint", "seed_everything",
    "set_bn_momentum", "step_lr", "torchrun_command",
]
