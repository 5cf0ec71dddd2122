import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from eon.train.checkpoint import load_checkpoint
from eon.train.distributed import EpochSampler, dist_info_from_env, torchrun_command

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))
import train_dummy as dummy  # noqa: E402
TIMEOUT_S = 150  # a 2-rank run takes ~10-20 s; bounded so a hang fails instead of blocking the suite


def test_torchrun_command():
    cmd = torchrun_command(4, ["train", "configs/x.yaml", "train.epochs=2"], max_restarts=2, port=29555)
    assert cmd[1:] == ["-m", "torch.distributed.run", "--nnodes=1", "--nproc-per-node=4",
                       "--master-addr=127.0.0.1", "--master-port=29555", "--max-restarts=2",
                       "-m", "eon.cli", "train", "configs/x.yaml", "train.epochs=2"]
    with pytest.raises(ValueError, match="nproc must be >= 1"):
        torchrun_command(0, [])


def test_epoch_sampler_order_depends_on_seed_and_epoch_only():
    def order(seed, epoch, rank=0, world_size=1, start=0):
        sampler = EpochSampler(10, seed, rank, world_size)
        sampler.set_epoch(epoch, start)
        return list(sampler)

    assert order(3, 1) == order(3, 1) and sorted(order(3, 1)) == list(range(10))
    assert order(3, 1) != order(3, 2) and order(3, 1) != order(4, 1)
    assert order(3, 1, start=4) == order(3, 1)[4:]
    shards = [order(3, 1, rank, 3) for rank in range(3)]
    assert [len(s) for s in shards] == [4, 4, 4]  # padded to equal length
    assert set(sum(shards, [])) == set(range(10))
    sampler = EpochSampler(10, 0)
    with pytest.raises(ValueError, match="start 11 outside"):
        sampler.set_epoch(0, start=11)
    with pytest.raises(ValueError, match="empty"):
        EpochSampler(0, 0)


def test_dist_info_from_env(monkeypatch):
    for name in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "TORCHELASTIC_RESTART_COUNT"):
        monkeypatch.delenv(name, raising=False)
    info = dist_info_from_env()
    assert (info.rank, info.world_size, info.is_main, info.is_distributed) == (0, 1, True, False)
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "2")
    with pytest.raises(ValueError, match="RANK=2 WORLD_SIZE=2"):
        dist_info_from_env()
    monkeypatch.setenv("RANK", "one")
    with pytest.raises(ValueError, match="RANK='one' is not an integer"):
        dist_info_from_env()


def _torchrun(run_dir, max_restarts=0, kill=()):
    # dummy.main: RUN_DIR EPOCHS DELAY BATCH CHECKPOINT_EVERY [KILL_RANK KILL_CALL]
    # 10 scenes, 2 ranks, 2 per batch -> 3 steps per epoch, 6 in all; checkpoints at 3, 4, 6
    argv = [str(run_dir), "2", "0", "2", "4", *map(str, kill)]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(HERE), str(HERE.parents[1])])}
    proc = subprocess.run(torchrun_command(2, argv, max_restarts, module="train_dummy"), env=env, cwd=HERE,
                          capture_output=True, text=True, timeout=TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return [json.loads(line) for line in (Path(run_dir) / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def two_rank_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("ddp")
    return run_dir, _torchrun(run_dir)


@pytest.mark.slow
def test_two_rank_gloo_run_finishes_and_rank0_checkpoints(two_rank_run):
    run_dir, rows = two_rank_run
    assert [r["step"] for r in rows] == [1, 2, 3, 4, 5, 6]  # one writer (rank 0)
    state = load_checkpoint(run_dir / "checkpoints" / "last.pt")
    assert (state["step"], state["epoch"], state["world_size"]) == (6, 2, 2)
    assert state["model"].keys() == dummy.make_model().state_dict().keys()  # saved unwrapped from DDP
    assert not [p for p in (run_dir / "checkpoints").iterdir() if p.name.startswith(".")]


@pytest.mark.slow
def test_killed_rank_is_restarted_and_resumes_from_the_checkpoint(tmp_path, two_rank_run):
    ref_dir, ref_rows = two_rank_run
    # rank 1 dies in its 6th loss call (step 6) on the first attempt; last.pt then holds step 4
    rows = _torchrun(tmp_path, max_restarts=1, kill=(1, 6))
    volatile = ("scenes_per_s", "memory_mb")
    strip = lambda rs: [{k: v for k, v in r.items() if k not in volatile} for r in rs]  # noqa: E731
    assert strip(rows) == strip(ref_rows)  # steps 5-6 redone after the restart, bitwise equal
    final = load_checkpoint(tmp_path / "checkpoints" / "last.pt")["model"]
    reference = load_checkpoint(ref_dir / "checkpoints" / "last.pt")["model"]
    assert all(torch.equal(final[k], reference[k]) for k in reference)
