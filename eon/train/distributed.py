"""Distributed data-parallel training under torchrun (torch.distributed elastic).

torchrun starts one process per rank with ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``,
``MASTER_ADDR``/``MASTER_PORT`` in the environment (and ``TORCHELASTIC_RESTART_COUNT``). The
trainer calls `setup_distributed`, which joins the process group when ``WORLD_SIZE > 1`` (gloo on
CPU, NCCL on CUDA); a plain ``python`` run is rank 0 of 1 and needs no process group. Rank 0
alone writes checkpoints and runs evaluation. With ``--max-restarts R`` torchrun restarts every
rank after a failure, and the trainer resumes from ``run_dir/checkpoints/last.pt``.

`launch` builds and runs the torchrun command for ``eon launch``.
"""

from __future__ import annotations

import datetime
import os
import socket
import subprocess
import sys
import warnings
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data.distributed import DistributedSampler


@dataclass(frozen=True)
class DistInfo:
    """Where this process sits in the job (rank 0 of 1 outside torchrun)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    restart_count: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def is_distributed(self) -> bool:
        return self.world_size > 1


def dist_info_from_env() -> DistInfo:
    """Read the torchrun environment variables (defaults: a single process)."""
    def get(name: str, default: int) -> int:
        value = os.environ.get(name, str(default))
        try:
            return int(value)
        except ValueError:
            raise ValueError(f"environment variable {name}={value!r} is not an integer") from None

    info = DistInfo(get("RANK", 0), get("WORLD_SIZE", 1), get("LOCAL_RANK", 0),
                    get("TORCHELASTIC_RESTART_COUNT", 0))
    if info.world_size < 1 or not 0 <= info.rank < info.world_size:
        raise ValueError(f"bad torchrun environment: RANK={info.rank} WORLD_SIZE={info.world_size}")
    return info


def setup_distributed(device_type: str, timeout_s: float = 600.0) -> DistInfo:
    """Join the process group when launched with ``WORLD_SIZE > 1`` (idempotent).

    ``device_type`` "cuda" uses NCCL (and selects GPU ``LOCAL_RANK``), anything else gloo.
    """
    info = dist_info_from_env()
    if info.is_distributed and not dist.is_initialized():
        if "MASTER_ADDR" not in os.environ or "MASTER_PORT" not in os.environ:
            raise ValueError("WORLD_SIZE > 1 but MASTER_ADDR/MASTER_PORT are not set: launch with torchrun")
        if device_type == "cuda":
            torch.cuda.set_device(info.local_rank)
        backend = "nccl" if device_type == "cuda" else "gloo"
        timeout = datetime.timedelta(seconds=timeout_s)
        dist.init_process_group(backend, store=_attempt_store(info, timeout), rank=info.rank,
                                world_size=info.world_size, timeout=timeout)
    return info


def _attempt_store(info: DistInfo, timeout: datetime.timedelta) -> dist.Store:
    """The rendezvous key-value store, in a namespace of its own for each elastic restart.

    torchelastic keeps one store for all restarts, so the keys the previous attempt's ranks
    published (their gloo addresses) would otherwise still be there and a restarted rank would
    try to connect to a dead peer.
    """
    # under torchelastic the agent hosts the store; a hand-made launch has rank 0 host it
    agent_hosts = os.environ.get("TORCHELASTIC_USE_AGENT_STORE") == "True"
    store = dist.TCPStore(os.environ["MASTER_ADDR"], int(os.environ["MASTER_PORT"]), info.world_size,
                          is_master=not agent_hosts and info.rank == 0, timeout=timeout, multi_tenant=True)
    return dist.PrefixStore(f"eon/attempt_{info.restart_count}", store)


def cleanup_distributed() -> None:
    """Leave the process group, if this process joined one."""
    if dist.is_initialized():
        dist.destroy_process_group()


class EpochSampler(DistributedSampler):
    """This rank's share of the dataset in an order that depends only on (seed, epoch).

    A `DistributedSampler` (shuffled with seed + epoch, padded so every rank gets the same count)
    that can start in the middle of an epoch: ``set_epoch(epoch, start=n)`` skips this rank's first
    n samples, which is how a resumed run sees exactly the batches it had not seen yet. Works
    without a process group (``world_size=1``).
    """

    def __init__(self, size: int, seed: int, rank: int = 0, world_size: int = 1, shuffle: bool = True):
        if size <= 0:
            raise ValueError("EpochSampler: the dataset is empty")
        # DistributedSampler only needs len(dataset)
        super().__init__(range(size), num_replicas=world_size, rank=rank, shuffle=shuffle, seed=seed,
                         drop_last=False)
        self.start = 0

    def set_epoch(self, epoch: int, start: int = 0) -> None:
        if not 0 <= start <= self.num_samples:
            raise ValueError(f"EpochSampler: start {start} outside [0, {self.num_samples}]")
        super().set_epoch(epoch)
        self.start = start

    def __iter__(self):
        return iter(list(super().__iter__())[self.start:])

    def __len__(self) -> int:
        return self.num_samples - self.start


def wrap_model(module: nn.Module, info: DistInfo, device: torch.device, sync_bn: bool = False) -> nn.Module:
    """Wrap ``module`` in DistributedDataParallel when distributed (else return it unchanged).

    ``module`` must return a tensor (the trainer wraps model + loss so that it returns the total
    loss; TensorDict outputs stay in the input TensorDict, which DDP does not need to see).
    SyncBatchNorm needs CUDA: on CPU ``sync_bn`` is ignored with a warning.
    """
    if not info.is_distributed:
        return module
    if sync_bn:
        if device.type == "cuda":
            module = nn.SyncBatchNorm.convert_sync_batchnorm(module)
        else:
            warnings.warn("sync_bn needs CUDA; keeping per-rank batch norm on CPU", stacklevel=2)
    device_ids = [device.index if device.index is not None else info.local_rank] if device.type == "cuda" else None
    return nn.parallel.DistributedDataParallel(module, device_ids=device_ids)


def all_reduce_mean(values: torch.Tensor, info: DistInfo) -> torch.Tensor:
    """Mean of ``values`` over ranks (a copy; unchanged when not distributed)."""
    values = values.detach().clone()
    if info.is_distributed:
        dist.all_reduce(values, op=dist.ReduceOp.SUM)
        values /= info.world_size
    return values


def any_rank(flag: bool, info: DistInfo, device: torch.device) -> bool:
    """True when ``flag`` is true on any rank (so that all ranks stop at the same step)."""
    if not info.is_distributed:
        return flag
    value = torch.tensor([1.0 if flag else 0.0], device=device)
    dist.all_reduce(value, op=dist.ReduceOp.MAX)
    return bool(value.item() > 0)


def barrier(info: DistInfo) -> None:
    if info.is_distributed:
        dist.barrier()


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free a moment ago on ``host`` (for MASTER_PORT)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def torchrun_command(nproc: int, argv: list[str], max_restarts: int = 0, port: int | None = None,
                     module: str = "eon.cli", python: str | None = None) -> list[str]:
    """The command line that runs ``python -m <module> <argv...>`` on ``nproc`` local ranks.

    Single node, loopback rendezvous on a free port; ``max_restarts`` elastic restarts (each
    restart resumes from the last checkpoint).
    """
    if nproc < 1:
        raise ValueError(f"nproc must be >= 1, got {nproc}")
    if max_restarts < 0:
        raise ValueError(f"max_restarts must be >= 0, got {max_restarts}")
    return [
        python or sys.executable, "-m", "torch.distributed.run",
        "--nnodes=1", f"--nproc-per-node={nproc}",
        "--master-addr=127.0.0.1", f"--master-port={port or free_port()}",
        f"--max-restarts={max_restarts}",
        "-m", module, *argv,
    ]


def launch(nproc: int, argv: list[str], max_restarts: int = 0, module: str = "eon.cli") -> int:
    """Run ``python -m eon.cli <argv...>`` (e.g. ``["train", "configs/x.yaml"]``) under torchrun.

    Blocks until the job ends and returns torchrun's exit code.
    """
    return subprocess.call(torchrun_command(nproc, list(argv), max_restarts, module=module))
