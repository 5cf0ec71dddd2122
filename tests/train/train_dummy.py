"""A tiny detector-shaped model, loss, dataset and collate for the trainer tests.

Random on purpose (dropout in the model, jitter in the dataset) so that exact resume is a real
test of the seeding, and with batch norm so that the BN momentum schedule matters.
"""

from __future__ import annotations

import torch

# one thread, as in the pytest process (tests/conftest.py): the SIGTERM test compares this
# subprocess's run with one made in-process, bitwise, and thread count changes float reductions
torch.set_num_threads(1)

from tensordict import TensorDict  # noqa: E402
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential  # noqa: E402
from torch import nn  # noqa: E402

POINTS, FEATURES, MAX_OBJECTS = 32, 1, 3


class TinyPointNet(nn.Module):
    """points [B,P,3], features [B,P,F] -> [B,7] (a box guess)."""

    def __init__(self, hidden: int = 16):
        super().__init__()
        self.net = nn.Sequential(nn.Conv1d(3 + FEATURES, hidden, 1), nn.BatchNorm1d(hidden), nn.ReLU(),
                                 nn.Dropout(0.3), nn.Conv1d(hidden, 7, 1))

    def forward(self, points, features):
        x = torch.cat([points, features], dim=-1).transpose(1, 2)
        return self.net(x).max(dim=-1).values


class TinyLoss(TensorDictModuleBase):
    """MSE of the guess to the first gt box + a small weight penalty; writes ("loss", ...)."""

    in_keys = [("pred", "box"), ("gt", "boxes"), ("gt", "mask")]
    out_keys = [("loss", "box"), ("loss", "size"), ("loss", "total")]

    def forward(self, td):
        pred, target = td["pred", "box"], td["gt", "boxes"][:, 0]
        box = (pred[:, :3] - target[:, :3]).pow(2).mean()
        size = (pred[:, 3:] - target[:, 3:]).pow(2).mean()
        td.set(("loss", "box"), box)
        td.set(("loss", "size"), size)
        td.set(("loss", "total"), box + 0.5 * size)
        return td


def make_model() -> TensorDictSequential:
    return TensorDictSequential(
        TensorDictModule(TinyPointNet(), in_keys=["points", "point_features"], out_keys=[("pred", "box")]))


class TinyScenes(torch.utils.data.Dataset):
    """``size`` fixed scenes; ``__getitem__`` jitters points with the global torch RNG."""

    def __init__(self, size: int = 10, seed: int = 123):
        g = torch.Generator().manual_seed(seed)
        self.scenes = []
        for i in range(size):
            k = 1 + i % MAX_OBJECTS
            boxes = torch.cat([torch.randn(k, 3, generator=g), torch.rand(k, 3, generator=g) + 0.2,
                               torch.rand(k, 1, generator=g)], dim=-1)
            self.scenes.append(TensorDict({
                "points": torch.randn(POINTS, 3, generator=g),
                "point_features": torch.rand(POINTS, FEATURES, generator=g),
                "instance": torch.full((POINTS,), -1, dtype=torch.long),
                "gt": {"boxes": boxes, "labels": torch.zeros(k, dtype=torch.long),
                       "symmetry": torch.zeros(k, dtype=torch.long)},
                "scene_index": torch.tensor(i),
            }, batch_size=[]))

    def __len__(self):
        return len(self.scenes)

    def __getitem__(self, index):
        scene = self.scenes[index].clone()
        scene["points"] = scene["points"] + 0.01 * torch.randn(POINTS, 3)
        return scene


def collate(scenes, max_objects: int = MAX_OBJECTS) -> TensorDict:
    """Stack scenes, padding gt to max_objects with a mask (the shape of eon's collate_scenes)."""
    out = []
    for s in scenes:
        k = s["gt", "boxes"].shape[0]
        gt = {
            "boxes": torch.zeros(max_objects, 7).index_copy(0, torch.arange(k), s["gt", "boxes"]),
            "labels": torch.zeros(max_objects, dtype=torch.long),
            "symmetry": torch.zeros(max_objects, dtype=torch.long),
            "mask": torch.arange(max_objects) < k,
        }
        out.append(TensorDict({"points": s["points"], "point_features": s["point_features"],
                               "instance": s["instance"], "gt": gt, "scene_index": s["scene_index"]},
                              batch_size=[]))
    return torch.stack(out)


class KillingLoss(TinyLoss):
    """Under torchrun: rank ``rank`` dies (exit 1) in its ``call``-th loss call, first attempt only."""

    def __init__(self, rank: int, call: int):
        super().__init__()
        self.rank, self.call, self.calls = rank, call, 0

    def forward(self, td):
        import os

        self.calls += 1
        if (self.calls == self.call and int(os.environ.get("RANK", 0)) == self.rank
                and os.environ.get("TORCHELASTIC_RESTART_COUNT", "0") == "0"):
            os._exit(1)
        return super().forward(td)


def main() -> None:
    """``python tests/train/train_dummy.py RUN_DIR EPOCHS DELAY_S [BATCH CHECKPOINT_EVERY [KILL_RANK KILL_CALL]]``.

    A fresh run (or, under a torchelastic restart, a resumed one) of the tiny model: killed from
    outside by the SIGTERM test, run under torchrun by the DDP tests.
    """
    import sys
    import time

    from eon.train import Trainer

    args = sys.argv[1:]
    run_dir, epochs, delay = args[0], int(args[1]), float(args[2])
    batch, every = (int(args[3]), int(args[4])) if len(args) > 4 else (4, 0)
    loss = KillingLoss(int(args[5]), int(args[6])) if len(args) > 6 else TinyLoss()

    class Slow(TinyScenes):
        def __getitem__(self, index):
            time.sleep(delay)
            return super().__getitem__(index)

    torch.manual_seed(0)
    config = tiny_config(epochs=epochs, batch_size=batch, checkpoint_every=every)
    Trainer(make_model(), loss, Slow(10), collate, config, run_dir).fit()


def tiny_config(**overrides):
    from eon.train import TrainConfig

    values = dict(epochs=3, batch_size=4, log_every=1, lr_decay_epochs=(1, 2), bn_momentum_step=1)
    values.update(overrides)
    return TrainConfig(**values)


if __name__ == "__main__":
    main()
