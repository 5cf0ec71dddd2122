"""The training loop: Adam, the authors' schedules, checkpoints, exact resume, DDP.

Exact resume. Every random stream is re-derived from the run's seed instead of being carried
along, so a checkpoint only needs ``step``/``epoch``/``batch_in_epoch`` to continue bitwise:

- the sampler's order is a function of (seed, epoch) (`EpochSampler`), and a resumed epoch skips
  the batches already done;
- each scene is loaded with torch/numpy/python RNGs seeded from (seed, epoch, scene index), so
  random augmentations repeat whichever worker (or the main process) loads it;
- each training step starts by seeding torch/numpy/python from (seed, step, rank), so dropout and
  any other randomness in the model or loss repeats too, even after an interrupt mid-step.

Run directory: ``config.yaml`` (the resolved config), ``metrics.jsonl`` (one JSON object per
logged step), ``checkpoints/last.pt`` (+ ``epoch_XXXX.pt`` at epoch ends), ``eval.jsonl`` and
``eval/epoch_XXXX.json``; with ``train.loggers`` also what those trackers write (`eon.train.tracking`:
``tracking.json``, and by default ``mlflow.db``, ``csv/``, ``tensorboard/``, ``wandb/``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import random
import resource
import shutil
import signal
import sys
import threading
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Literal

import numpy as np
import torch
import yaml
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from torch import nn
from torch.utils.data import DataLoader, Dataset

from eon.locks import release_pid_lock, take_pid_lock_or_refuse
from eon.ops.allocator import reuse_freed_memory
from eon.train.checkpoint import FORMAT, CheckpointError, load_checkpoint, model_differences, save_checkpoint
from eon.train.distributed import (
    EpochSampler,
    all_reduce_mean,
    any_rank,
    barrier,
    setup_distributed,
    wrap_model,
)
from eon.train.schedules import bn_momentum, set_bn_momentum, set_lr, step_lr


@dataclass
class TrainConfig:
    """Optimisation settings (defaults: the authors' recipe)."""

    epochs: int = 180
    batch_size: int = 8  # per rank
    lr: float = 1e-3
    weight_decay: float = 0.0
    optimizer: Literal["adam", "adamw"] = "adam"  # adamw: decoupled weight decay (Group-Free-3D)
    decoder_lr_scale: float = 1.0  # a transformer decoder's parameters train at lr * this (Group-Free-3D: 0.1)
    lr_decay_epochs: tuple[int, ...] = (80, 120, 160)
    lr_decay: float = 0.1
    bn_momentum_init: float = 0.5
    bn_momentum_decay: float = 0.5
    bn_momentum_step: int = 20
    bn_momentum_min: float = 0.001
    grad_clip_norm: float | None = None
    amp: bool = False  # mixed precision: bf16 autocast (CUDA without bf16: fp16 + GradScaler); weights stay float32
    seed: int = 0
    checkpoint_every: int = 0  # steps; 0 = only at epoch ends and at the end
    log_every: int = 10  # steps
    num_workers: int = 0
    device: str = "auto"  # "auto" (CUDA if available), "cpu", "cuda", "cuda:N"
    sync_bn: bool = False  # SyncBatchNorm under DDP (CUDA only)
    num_threads: int = 0  # torch CPU threads for this process; 0 = torch's default. Several
    # training processes sharing a few cores run much faster at 1 thread each than at the default
    loggers: tuple[str, ...] = ()  # trackers beside metrics.jsonl: csv, tensorboard, mlflow, wandb (eon.train.tracking)
    tracking_uri: str | None = None  # MLflow's store; None: sqlite:///<run dir>/mlflow.db
    tracking_dir: str | None = None  # where csv/, tensorboard/, wandb/ go; None: the run directory

    def __post_init__(self) -> None:
        def integer(name: str, minimum: int) -> None:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
                raise ValueError(f"TrainConfig.{name} must be an integer >= {minimum}, got {value!r}")

        def number(name: str, low: float, high: float = math.inf, low_open: bool = True) -> None:
            value = getattr(self, name)
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            ok = ok and (value > low if low_open else value >= low) and value <= high
            if not ok:
                interval = f"{'(' if low_open else '['}{low}, {high}]"
                raise ValueError(f"TrainConfig.{name} must be a finite number in {interval}, got {value!r}")

        for name in ("epochs", "batch_size", "bn_momentum_step", "log_every"):
            integer(name, 1)
        for name in ("seed", "checkpoint_every", "num_workers", "num_threads"):
            integer(name, 0)
        number("lr", 0.0)
        number("weight_decay", 0.0, low_open=False)
        number("decoder_lr_scale", 0.0)
        if self.optimizer not in ("adam", "adamw"):
            raise ValueError(f"TrainConfig.optimizer must be 'adam' or 'adamw', got {self.optimizer!r}")
        number("lr_decay", 0.0, 1.0)
        for name in ("bn_momentum_init", "bn_momentum_decay", "bn_momentum_min"):
            number(name, 0.0, 1.0)
        if self.grad_clip_norm is not None:
            number("grad_clip_norm", 0.0)
        decay_epochs = self.lr_decay_epochs
        if isinstance(decay_epochs, (list, tuple)) and all(
                isinstance(e, int) and not isinstance(e, bool) and e >= 0 for e in decay_epochs):
            self.lr_decay_epochs = tuple(sorted(decay_epochs))
        else:
            raise ValueError(f"TrainConfig.lr_decay_epochs must be a list of integers >= 0, got {decay_epochs!r}")
        for name in ("amp", "sync_bn"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"TrainConfig.{name} must be true or false, got {getattr(self, name)!r}")
        if not isinstance(self.loggers, (list, tuple)) or not all(isinstance(n, str) for n in self.loggers):
            raise ValueError(f"TrainConfig.loggers must be a list of tracker names, got {self.loggers!r}")
        self.loggers = tuple(dict.fromkeys(self.loggers))
        if self.loggers:
            from eon.train.tracking import check_logger_names  # imports torchrl: only when asked for

            check_logger_names(self.loggers)
        for name in ("tracking_uri", "tracking_dir"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, str) or not value.strip()):
                raise ValueError(f"TrainConfig.{name} must be a non-empty string or null, got {value!r}")
        resolve_device(self.device)  # raises on a malformed device string

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> TrainConfig:
        """Build from a plain dict (e.g. a YAML section); unknown keys raise ValueError."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown TrainConfig keys {unknown}; known: {sorted(known)}")
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        values = dataclasses.asdict(self)
        values["lr_decay_epochs"] = list(self.lr_decay_epochs)
        values["loggers"] = list(self.loggers)
        return values


def build_optimizer(net: nn.Module, config: TrainConfig) -> torch.optim.Optimizer:
    """Adam or AdamW over ``net``'s parameters. With ``decoder_lr_scale`` != 1 the parameters of
    every module whose class says ``lr_group = "decoder"`` (Group-Free-3D's `DecoderTransformer`:
    attention layers, projections and positional terms; not its prediction heads, as in the
    authors' code) form a second group whose learning rate `set_lr` keeps at ``lr *
    decoder_lr_scale``; the first group is the rest."""
    params = list(net.parameters())
    slow = set()
    if config.decoder_lr_scale != 1.0:
        slow = {id(p) for m in net.modules() if getattr(m, "lr_group", None) == "decoder" for p in m.parameters()}
        if not slow:
            raise ValueError("train.decoder_lr_scale applies to a transformer decoder; this model has none "
                             "(set it to 1.0 or use group_free / eon_group_free)")
    groups = [{"params": [p for p in params if id(p) not in slow], "lr_scale": 1.0}]
    if slow:
        groups.append({"params": [p for p in params if id(p) in slow], "lr_scale": config.decoder_lr_scale,
                       "lr": config.lr * config.decoder_lr_scale})
    optimizer = torch.optim.AdamW if config.optimizer == "adamw" else torch.optim.Adam
    return optimizer(groups, lr=config.lr, weight_decay=config.weight_decay)


def resolve_device(device: str) -> torch.device:
    """``"auto"`` -> CUDA if available else CPU; otherwise ``torch.device(device)`` (cpu/cuda only)."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        resolved = torch.device(device)
    except (RuntimeError, TypeError):
        raise ValueError(f"TrainConfig.device {device!r} is not a device (use auto, cpu, cuda or cuda:N)") from None
    if resolved.type not in ("cpu", "cuda"):
        raise ValueError(f"TrainConfig.device {device!r}: only cpu and cuda are supported")
    if resolved.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {device!r} asked for, but this torch has no CUDA device "
                         f"(torch {torch.__version__}; use cpu or auto)")
    return resolved


def derive_seed(seed: int, *parts: Any) -> int:
    """A 63-bit seed that depends only on ``seed`` and ``parts`` (stable across processes)."""
    text = ":".join(str(p) for p in (seed, *parts)).encode()
    return int.from_bytes(hashlib.blake2b(text, digest_size=8).digest(), "little") >> 1


def seed_everything(seed: int) -> None:
    """Seed torch (CPU and CUDA), numpy and python's ``random``."""
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


class SeededScenes(Dataset):
    """``dataset[i]`` loaded with all RNGs seeded from (seed, epoch, i): augmentations repeat."""

    def __init__(self, dataset, seed: int, epoch: int):
        self.dataset, self.seed, self.epoch = dataset, seed, epoch

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int):
        seed_everything(derive_seed(self.seed, "scene", self.epoch, index))
        return self.dataset[index]


def _stages_for_loss(model: nn.Module, loss_module: nn.Module) -> nn.Module:
    """The stages of a TensorDictSequential that the loss needs (sharing their parameters):
    post-processing (NMS) writes nothing a loss reads, so training skips it."""
    if not isinstance(model, TensorDictSequential):
        return model
    produced = set(model.out_keys)
    needed = [key for key in getattr(loss_module, "in_keys", []) if key in produced]
    return model.select_subsequence(out_keys=needed) if needed else model


class ModelWithLoss(nn.Module):
    """Runs the detector graph on a batch [B], then the loss; returns ``{loss name: scalar}``.

    The graph writes its outputs into the batch. The loss runs on a shallow copy of it with
    batch size [] so that scalar ``("loss", name)`` entries fit (a [B] TensorDict cannot hold a
    scalar); a loss that returns a new TensorDict instead works too. Returning a plain dict of
    tensors keeps DDP happy. The result always has "total" (= ``("loss", "total")``).
    """

    def __init__(self, model: nn.Module, loss_module: nn.Module):
        super().__init__()
        self.model, self.loss_module = model, loss_module

    def forward(self, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        # selected per call, not stored: a stored copy of the module tree would go stale when
        # DDP's SyncBatchNorm conversion replaces modules
        _stages_for_loss(self.model, self.loss_module)(batch)
        scalars = batch.copy()
        scalars.batch_size = torch.Size([])
        out = self.loss_module(scalars)
        out = scalars if out is None else out
        if ("loss", "total") not in out.keys(include_nested=True):
            raise ValueError("the loss module wrote no ('loss', 'total')")
        losses = out["loss"]
        return {"/".join(k) if isinstance(k, tuple) else k: losses.get(k)
                for k in losses.keys(include_nested=True, leaves_only=True)}


class Trainer:
    """Train ``model`` with ``loss_module`` on ``train_dataset``; see the module docstring.

    ``collate_fn(list of scene TensorDicts) -> batch TensorDict [B]``; ``eval_fn(model, epoch) ->
    dict`` of numbers (or one level of nested dicts), run on rank 0 under ``torch.no_grad`` with
    the model in eval mode every ``eval_every_epochs`` epochs and after the last one.
    ``resolved_config`` (a plain dict) is written to ``run_dir/config.yaml``.
    ``on_step(trainer, step)``, if given, is called on every rank after each optimizer step (e.g.
    to publish a probe scene); an exception in it warns once and training goes on.
    """

    def __init__(self, model: nn.Module, loss_module: nn.Module, train_dataset, collate_fn: Callable,
                 config: TrainConfig, run_dir: str | os.PathLike, telemetry=None,
                 eval_fn: Callable | None = None, eval_every_epochs: int = 0,
                 resolved_config: dict | None = None, on_step: Callable[[Trainer, int], None] | None = None):
        if not isinstance(config, TrainConfig):
            raise ValueError(f"config must be a TrainConfig, got {type(config).__name__}")
        if len(train_dataset) == 0:
            raise ValueError("the training dataset is empty")
        if not callable(collate_fn):
            raise ValueError("collate_fn must be callable")
        if isinstance(eval_every_epochs, bool) or not isinstance(eval_every_epochs, int) or eval_every_epochs < 0:
            raise ValueError(f"eval_every_epochs must be an integer >= 0, got {eval_every_epochs!r}")
        self.config, self.run_dir = config, Path(run_dir)
        self.dataset, self.collate_fn = train_dataset, collate_fn
        self.telemetry, self.eval_fn, self.eval_every_epochs = telemetry, eval_fn, eval_every_epochs
        self.resolved_config = resolved_config if resolved_config is not None else {"train": config.to_dict()}
        self.on_step = on_step

        device = resolve_device(config.device)
        self.dist = setup_distributed(device.type)
        if device.type == "cuda" and device.index is None:
            device = torch.device("cuda", self.dist.local_rank if self.dist.is_distributed else torch.cuda.current_device())
        self.device = device
        self.model, self.loss_module = model.to(device), loss_module.to(device)
        self.net = wrap_model(ModelWithLoss(self.model, self.loss_module), self.dist, device, config.sync_bn)
        self.optimizer = build_optimizer(self.net, config)
        self.sampler = EpochSampler(len(train_dataset), config.seed, self.dist.rank, self.dist.world_size)

        self.amp_dtype = None  # the autocast dtype of the forward pass and loss, None: float32
        if config.amp and device.type == "cuda":
            self.amp_dtype = torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
        elif config.amp:
            self.amp_dtype = torch.bfloat16  # CPU autocast: matmuls and convolutions in bf16
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.amp_dtype == torch.float16)

        self.step = 0  # optimizer steps done
        self._saved_step: int | None = None  # the step of the newest complete checkpoint
        self.epoch = 0  # epoch in progress
        self.batch_in_epoch = 0  # batches of that epoch done
        self._stop_signal: int | None = None
        self._boundary_buffers: list[torch.Tensor] | None = None  # during a step: buffers before it
        self._telemetry_failed: set[str] = set()
        self.tracking = None  # rank 0's trackers (train.loggers) during fit
        self._elapsed_before = 0.0  # seconds of training sessions before this one (from the checkpoint)
        self._session_start: float | None = None

    # ------------------------------------------------------------------ paths

    @property
    def checkpoint_dir(self) -> Path:
        return self.run_dir / "checkpoints"

    @property
    def last_checkpoint(self) -> Path:
        return self.checkpoint_dir / "last.pt"

    # ------------------------------------------------------------------ main loop

    def fit(self, resume: bool | str | os.PathLike = False, max_steps: int | None = None) -> dict:
        """Train until ``config.epochs`` (or ``max_steps`` total steps) and return a summary.

        ``resume``: False (fresh; refuses a run_dir that already has a checkpoint), "auto"
        (``checkpoints/last.pt`` if it exists), True (it must exist) or a checkpoint path. A
        torchelastic restart (``TORCHELASTIC_RESTART_COUNT > 0``) always resumes as "auto".
        SIGTERM/SIGINT stop at the next step boundary, write ``last.pt`` and then re-deliver the
        signal; a KeyboardInterrupt raised elsewhere also writes ``last.pt`` before propagating.
        """
        if max_steps is not None and (isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 0):
            raise ValueError(f"max_steps must be None or an integer >= 0, got {max_steps!r}")
        lock = lock_run_dir(self.run_dir) if self.dist.is_main else None
        try:
            return self._fit(resume, max_steps)
        finally:
            if lock is not None:
                release_pid_lock(lock)

    def _fit(self, resume, max_steps: int | None) -> dict:
        if self.config.num_threads:
            torch.set_num_threads(self.config.num_threads)
        if self.device.type == "cpu":
            reuse_freed_memory()  # each step's large temporaries reuse the last step's memory
        path = self._resume_path(resume)
        if path is not None:
            self.load(path)
        if self.dist.is_main:
            self._prepare_run_dir()
        self._publish("publish_config", self.resolved_config)

        self._session_start = time.perf_counter()
        previous_handlers = self._install_signal_handlers()
        outcome = "FAILED"  # how the trackers' run ends
        try:
            if self.dist.is_main and self.config.loggers:
                self.tracking = self._open_tracking()
            # a resumed run already at max_steps trains nothing more
            while self.epoch < self.config.epochs and (max_steps is None or self.step < max_steps):
                if self._train_epoch(max_steps):
                    break
            outcome = "FINISHED" if self._stop_signal is None else "KILLED"
        except OSError as err:  # disk full, quota, I/O error: one line that says what is safe
            raise OSError(err.errno, self._stopped_by(err), err.filename) from None
        except KeyboardInterrupt:
            outcome = "KILLED"
            if self._boundary_buffers is not None:
                # interrupted mid-step: the forward pass already moved the batch-norm statistics
                for buffer, saved in zip(self.net.buffers(), self._boundary_buffers):
                    buffer.copy_(saved)
            self._save_last()  # the state after the last completed step
            raise
        finally:
            self._restore_signal_handlers(previous_handlers)
            self._elapsed_before, self._session_start = self.elapsed_s, None
            if sys.stderr.isatty() and self.dist.is_main:
                print(file=sys.stderr)
            if self.tracking is not None:
                # the final checkpoint goes with a run that ended normally (not after a signal)
                done = outcome == "FINISHED" and self.last_checkpoint.exists()
                self.tracking.close(outcome, self.last_checkpoint if done else None)
                self.tracking = None
        summary = {"step": self.step, "epoch": self.epoch, "checkpoint": str(self.last_checkpoint),
                   "stopped_by_signal": self._stop_signal}
        self._publish("update_status", step=self.step, epoch=self.epoch, checkpoint=str(self.last_checkpoint),
                      metrics={})
        if self._stop_signal is not None:
            signal.raise_signal(self._stop_signal)  # now with the previous handler
        return summary

    def _train_epoch(self, max_steps: int | None) -> bool:
        """Run (the rest of) epoch ``self.epoch``; True when training must stop early."""
        cfg, epoch = self.config, self.epoch
        set_lr(self.optimizer, step_lr(epoch, cfg.lr, cfg.lr_decay_epochs, cfg.lr_decay))
        set_bn_momentum(self.net, bn_momentum(epoch, cfg.bn_momentum_init, cfg.bn_momentum_decay,
                                              cfg.bn_momentum_step, cfg.bn_momentum_min))
        self.sampler.set_epoch(epoch, start=min(self.batch_in_epoch * cfg.batch_size, self.sampler.num_samples))
        loader = DataLoader(
            SeededScenes(self.dataset, cfg.seed, epoch), batch_size=cfg.batch_size, sampler=self.sampler,
            collate_fn=self.collate_fn, num_workers=cfg.num_workers, pin_memory=self.device.type == "cuda",
            # the generator only keeps the DataLoader off the global RNG; the data is seeded per scene
            generator=torch.Generator().manual_seed(derive_seed(cfg.seed, "loader", epoch)),
        )
        batches_per_epoch = self.batch_in_epoch + len(loader)
        self.net.train()
        tick, scenes = time.perf_counter(), 0
        for batch in loader:
            seed_everything(derive_seed(cfg.seed, "step", self.step, self.dist.rank))
            self._boundary_buffers = [b.detach().clone() for b in self.net.buffers()]  # small (BN stats)
            losses = self._train_step(batch)
            self._boundary_buffers = None
            self.step += 1
            self.batch_in_epoch += 1
            scenes += batch.batch_size[0] if isinstance(batch, TensorDictBase) else cfg.batch_size
            if self.step % cfg.log_every == 0:
                elapsed = time.perf_counter() - tick
                self._log(losses, scenes * self.dist.world_size / max(elapsed, 1e-9), batches_per_epoch)
                tick, scenes = time.perf_counter(), 0
            if self.on_step is not None:
                self._call_on_step()
            stop = self._stop_signal is not None or (max_steps is not None and self.step >= max_steps)
            stop = any_rank(stop, self.dist, self.device)
            if stop or (cfg.checkpoint_every and self.step % cfg.checkpoint_every == 0):
                self._save_last()
            if stop:
                return True
        self.epoch += 1
        self.batch_in_epoch = 0
        self._save_last(copy_as=f"epoch_{self.epoch - 1:04d}.pt")
        if self.eval_fn is not None and self.eval_every_epochs and (
                self.epoch % self.eval_every_epochs == 0 or self.epoch == cfg.epochs):
            self._evaluate(epoch)
        return max_steps is not None and self.step >= max_steps

    def _train_step(self, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        """One optimizer step; returns the detached losses by name."""
        if not isinstance(batch, TensorDictBase):
            raise ValueError(f"collate_fn must return a TensorDict, got {type(batch).__name__}")
        batch = batch.to(self.device, non_blocking=True)
        with torch.autocast(self.device.type, dtype=self.amp_dtype or torch.float32, enabled=self.amp_dtype is not None):
            losses = self.net(batch)
        total = losses["total"]
        if total.dim() != 0:
            raise ValueError(f"('loss', 'total') must be a scalar, got shape {tuple(total.shape)}")
        if not torch.isfinite(total):
            bad = {k: v.item() for k, v in losses.items() if v.numel() == 1 and not math.isfinite(v.item())}
            raise ValueError(f"non-finite loss at step {self.step} (epoch {self.epoch}): {bad}")
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(total).backward()
        if self.config.grad_clip_norm is not None:
            self.scaler.unscale_(self.optimizer)
            nn.utils.clip_grad_norm_(self.net.parameters(), self.config.grad_clip_norm)
        self.scaler.step(self.optimizer)
        self.scaler.update()
        return {name: value.detach() for name, value in losses.items()}

    # ------------------------------------------------------------------ logging

    def _log(self, local: dict[str, torch.Tensor], scenes_per_s: float, batches_per_epoch: int) -> None:
        values = all_reduce_mean(torch.stack([v.float().mean() for v in local.values()]), self.dist).tolist()
        metrics = {"lr": self.optimizer.param_groups[0]["lr"]}
        metrics.update({f"loss/{name}": value for name, value in zip(local, values)})
        metrics.update(scenes_per_s=scenes_per_s, memory_mb=_memory_mb(self.device))
        # each rank publishes its own losses; the file holds the mean over ranks
        self._publish("publish_metrics", self.step, self.epoch,
                      {**metrics, **{f"loss/{k}": v.float().mean().item() for k, v in local.items()}})
        if not self.dist.is_main:
            return
        with open(self.run_dir / "metrics.jsonl", "a") as f:
            f.write(json.dumps({"step": self.step, "epoch": self.epoch, **metrics}) + "\n")
        if self.tracking is not None:
            self.tracking.log_scalars(metrics, self.step)
        tty = sys.stderr.isatty()
        line = (f"epoch {self.epoch + 1}/{self.config.epochs} [{self.batch_in_epoch}/{batches_per_epoch}] "
                f"step {self.step} loss {metrics.get('loss/total', float('nan')):.4f} "
                f"lr {metrics['lr']:.2e} {scenes_per_s:.1f} scenes/s")
        print(("\r" + line + "\033[K") if tty else line, end="" if tty else "\n", file=sys.stderr, flush=True)

    def _open_tracking(self):
        """Rank 0's trackers (`eon.train.tracking`), with the run's config logged as hparams."""
        from eon.train.tracking import Tracking

        cfg = self.config
        tracking = Tracking.open(cfg.loggers, self.run_dir, str(self.resolved_config.get("name", self.run_dir.name)),
                                 cfg.tracking_uri, cfg.tracking_dir, start_step=self.step)
        tracking.log_hparams(self.resolved_config)
        return tracking

    def _publish(self, method: str, *args, **kwargs) -> None:
        """Call a telemetry method; it must never break training (a failure warns once)."""
        if self.telemetry is None:
            return
        try:
            getattr(self.telemetry, method)(*args, **kwargs)
        except Exception as exc:
            if method not in self._telemetry_failed:
                self._telemetry_failed.add(method)
                warnings.warn(f"telemetry {method} failed ({type(exc).__name__}: {exc}); training goes on",
                              stacklevel=2)

    def _call_on_step(self) -> None:
        """Run the ``on_step`` hook; it must never break training (a failure warns once)."""
        try:
            self.on_step(self, self.step)
        except Exception as exc:
            if "on_step" not in self._telemetry_failed:
                self._telemetry_failed.add("on_step")
                warnings.warn(f"on_step hook failed ({type(exc).__name__}: {exc}); training goes on", stacklevel=2)

    def _evaluate(self, epoch: int) -> None:
        """Rank 0 runs eval_fn; the other ranks wait."""
        if self.dist.is_main:
            self.model.eval()
            with torch.no_grad():
                results = self.eval_fn(self.model, epoch)
            self.model.train()
            record = {"step": self.step, "epoch": epoch, "results": results}
            (self.run_dir / "eval").mkdir(exist_ok=True)
            (self.run_dir / "eval" / f"epoch_{epoch:04d}.json").write_text(json.dumps(record, indent=2))
            with open(self.run_dir / "eval.jsonl", "a") as f:
                f.write(json.dumps(record) + "\n")
            if self.tracking is not None:
                self.tracking.log_eval(results, self.step)
            self._publish("publish_eval", self.step, results)
        barrier(self.dist)

    # ------------------------------------------------------------------ checkpoints

    def state_dict(self) -> dict:
        return {
            "format": FORMAT,
            "step": self.step,
            "epoch": self.epoch,
            "batch_in_epoch": self.batch_in_epoch,
            "model": self.model.state_dict(),
            "loss_module": self.loss_module.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scaler": self.scaler.state_dict() if self.scaler.is_enabled() else None,
            "train_config": self.config.to_dict(),
            "world_size": self.dist.world_size,
            "seed": self.config.seed,
            "config": self.resolved_config,  # the experiment, so a checkpoint is self-describing
            "elapsed_s": self.elapsed_s,
        }

    @property
    def elapsed_s(self) -> float:
        """Wall-clock seconds this run has trained, over every session (resumes) so far."""
        running = 0.0 if self._session_start is None else time.perf_counter() - self._session_start
        return self._elapsed_before + running

    def load(self, path: str | os.PathLike) -> None:
        """Restore model, loss, optimizer, scaler and position from a checkpoint."""
        try:
            state = load_checkpoint(path, map_location=self.device)
        except CheckpointError as err:  # unreadable: an intact epoch checkpoint of this run may stand in
            epochs = sorted(self.checkpoint_dir.glob("epoch_*.pt"))
            if Path(path) != self.last_checkpoint or not epochs:
                raise
            raise CheckpointError(f"{err}; the newest epoch checkpoint {epochs[-1]} is kept apart: copy it to "
                                  f"{self.last_checkpoint} to resume from there") from None
        differences = model_differences(state.get("config"), self.resolved_config)
        if differences:  # resuming with other model overrides would silently rewrite config.yaml
            raise CheckpointError(f"checkpoint {path}: the run was trained with other model settings ("
                                  + "; ".join(differences) + "); resume with the run's settings or use another --out")
        try:
            self.model.load_state_dict(state["model"])
            self.loss_module.load_state_dict(state.get("loss_module", {}))
            self.optimizer.load_state_dict(state["optimizer"])
        except (RuntimeError, ValueError, KeyError) as exc:
            raise CheckpointError(f"checkpoint {path}: does not fit this model ({exc})") from exc
        if state.get("scaler") and self.scaler.is_enabled():
            self.scaler.load_state_dict(state["scaler"])
        saved = state.get("train_config", {})
        changed = [k for k in ("seed", "batch_size") if saved.get(k) != getattr(self.config, k)]
        if state.get("world_size") != self.dist.world_size:
            changed.append("world_size")
        if changed:
            warnings.warn(f"resuming {path} with different {changed}: the continuation will not repeat "
                          "the original run exactly", stacklevel=2)
        self.step, self.epoch, self.batch_in_epoch = state["step"], state["epoch"], state["batch_in_epoch"]
        self._saved_step = self.step
        self._elapsed_before = float(state.get("elapsed_s", 0.0))

    def _stopped_by(self, err: OSError) -> str:
        """The message for a system error that stops training: what failed and what is intact."""
        if self._saved_step is None:
            safe = "no checkpoint had been written yet"
        else:
            safe = f"the last checkpoint {self.last_checkpoint} (step {self._saved_step}) is intact"
        return (f"{err.strerror or err} (training stopped at step {self.step}); {safe}: "
                "fix the cause (free disk space?) and continue with --resume")

    def _save_last(self, copy_as: str | None = None) -> None:
        if not self.dist.is_main:
            return
        save_checkpoint(self.last_checkpoint, self.state_dict())
        self._saved_step = self.step
        if copy_as is not None:
            tmp = self.checkpoint_dir / f".{copy_as}.tmp"
            try:
                shutil.copyfile(self.last_checkpoint, tmp)
                os.replace(tmp, self.checkpoint_dir / copy_as)
            finally:
                tmp.unlink(missing_ok=True)
        self._publish("update_status", step=self.step, epoch=self.epoch, checkpoint=str(self.last_checkpoint),
                      metrics={})

    def _resume_path(self, resume) -> Path | None:
        if resume is False and self.dist.restart_count > 0:
            resume = "auto"  # an elastic restart of the same command continues the run
        if resume is False or resume is None:
            if self.last_checkpoint.exists():
                raise ValueError(f"{self.run_dir} already holds a checkpoint ({self.last_checkpoint}); "
                                 "continue it with --resume (Python: resume='auto') or use a new run directory")
            return None
        if resume == "auto":
            return self.last_checkpoint if self.last_checkpoint.exists() else None
        path = self.last_checkpoint if resume is True else Path(resume)
        if not path.is_file():
            raise CheckpointError(f"checkpoint {path}: no such file (cannot resume)")
        return path

    def _prepare_run_dir(self) -> None:
        self.checkpoint_dir.mkdir(parents=True, exist_ok=True)
        # half-written checkpoints of a killed run (the run directory is locked: none is being written)
        for stale in self.checkpoint_dir.glob(".*.pt.*.tmp"):
            stale.unlink(missing_ok=True)
        plain = json.loads(json.dumps(self.resolved_config, default=str))  # tuples -> lists etc.
        (self.run_dir / "config.yaml").write_text(yaml.safe_dump(plain, sort_keys=False))
        # drop what an interrupted run logged after its last checkpoint (all of it for a fresh
        # run): it is about to be redone
        _keep_lines(self.run_dir / "metrics.jsonl", lambda r: r.get("step", 0) <= self.step)
        _keep_lines(self.run_dir / "eval.jsonl", lambda r: r.get("epoch", 0) < self.epoch)

    # ------------------------------------------------------------------ signals

    def _install_signal_handlers(self) -> dict:
        if threading.current_thread() is not threading.main_thread():
            return {}
        previous = {}
        for sig in (signal.SIGTERM, signal.SIGINT):
            previous[sig] = signal.signal(sig, self._on_signal)
        return previous

    def _restore_signal_handlers(self, previous: dict) -> None:
        for sig, handler in previous.items():
            signal.signal(sig, handler)

    def _on_signal(self, signum, frame) -> None:
        if signum == signal.SIGINT and self._stop_signal is not None:
            raise KeyboardInterrupt  # a second Ctrl-C: stop now (last.pt is still written)
        self._stop_signal = signum


RUN_LOCK = ".train.lock"  # in a run directory while a training writes it


def lock_run_dir(run_dir: Path) -> Path:
    """Take ``run_dir/.train.lock`` (holding this process's pid) so that two trainings never write
    one run directory at once; a lock whose process is gone is taken over. Returns the lock path."""
    run_dir.mkdir(parents=True, exist_ok=True)
    return take_pid_lock_or_refuse(run_dir / RUN_LOCK, f"run directory {run_dir} is in use by another "
                                   "training (pid {pid}); wait for it to end, or use another --out")


def _memory_mb(device: torch.device) -> float:
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: kilobytes


def _keep_lines(path: Path, keep: Callable[[dict], bool]) -> None:
    if not path.exists():
        return
    kept = []
    for line in path.read_text().splitlines():
        try:
            if keep(json.loads(line)):
                kept.append(line)
        except json.JSONDecodeError:
            continue  # a line cut by the kill
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text("".join(line + "\n" for line in kept))
    os.replace(tmp, path)
