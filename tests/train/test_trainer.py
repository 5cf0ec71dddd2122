import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from eon.train import TrainConfig, Trainer
from eon.train.checkpoint import CheckpointError, load_checkpoint
from eon.train.schedules import bn_momentum, step_lr

sys.path.insert(0, str(Path(__file__).parent))
import train_dummy as dummy  # noqa: E402

VOLATILE = ("scenes_per_s", "memory_mb")


def make_trainer(run_dir, loss=None, dataset=None, model_seed=0, **config):
    torch.manual_seed(model_seed)
    return Trainer(dummy.make_model(), loss or dummy.TinyLoss(), dataset or dummy.TinyScenes(10), dummy.collate,
                   dummy.tiny_config(**config), run_dir)


def metrics(run_dir) -> list[dict]:
    lines = (Path(run_dir) / "metrics.jsonl").read_text().splitlines()
    return [{k: v for k, v in json.loads(line).items() if k not in VOLATILE} for line in lines]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted run: 3 epochs x 3 batches (the last one partial), its metrics and model."""
    run_dir = tmp_path_factory.mktemp("reference")
    trainer = make_trainer(run_dir)
    summary = trainer.fit()
    return metrics(run_dir), trainer.model.state_dict(), summary


def test_reference_run_follows_the_schedules(reference):
    rows, state, summary = reference
    assert summary["step"] == 9 and summary["epoch"] == 3
    assert [r["step"] for r in rows] == list(range(1, 10))
    assert [r["epoch"] for r in rows] == [0] * 3 + [1] * 3 + [2] * 3
    assert [r["lr"] for r in rows] == [step_lr(r["epoch"], 1e-3, (1, 2), 0.1) for r in rows]
    assert set(rows[0]) >= {"loss/total", "loss/box", "loss/size"}
    assert all(r["loss/total"] == pytest.approx(r["loss/box"] + 0.5 * r["loss/size"]) for r in rows)


def test_bn_momentum_schedule_is_applied(tmp_path):
    trainer = make_trainer(tmp_path, epochs=2)
    trainer.fit()
    bn = trainer.model[0].module.net[1]
    assert bn.momentum == bn_momentum(1, 0.5, 0.5, 1, 0.001) == 0.25


def _assert_same_run(run_dir, reference):
    rows, state, _ = reference
    assert metrics(run_dir) == rows  # bitwise: JSON floats round-trip exactly
    final = load_checkpoint(Path(run_dir) / "checkpoints" / "last.pt")["model"]
    for key, value in state.items():
        assert torch.equal(final[key], value), key


def test_resume_in_the_middle_of_an_epoch_repeats_the_run_exactly(tmp_path, reference):
    first = make_trainer(tmp_path)
    assert first.fit(max_steps=4)["step"] == 4  # stops after 1 batch of epoch 1
    ck = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    assert (ck["step"], ck["epoch"], ck["batch_in_epoch"]) == (4, 1, 1)
    # a different initialisation proves the weights come from the checkpoint
    make_trainer(tmp_path, model_seed=99).fit(resume="auto")
    _assert_same_run(tmp_path, reference)


def test_resume_at_max_steps_trains_no_further_step(tmp_path):
    assert make_trainer(tmp_path).fit(max_steps=2)["step"] == 2
    assert make_trainer(tmp_path).fit(resume="auto", max_steps=2)["step"] == 2
    assert load_checkpoint(tmp_path / "checkpoints" / "last.pt")["step"] == 2


def test_a_run_directory_in_use_by_another_training_is_refused(tmp_path):
    import subprocess
    import sys

    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        (tmp_path / ".train.lock").write_text(str(other.pid))
        with pytest.raises(ValueError, match=f"in use by another training \\(pid {other.pid}\\)"):
            make_trainer(tmp_path).fit(max_steps=1)
        assert not (tmp_path / "checkpoints" / "last.pt").exists()
    finally:
        other.kill()
        other.wait()
    # the holder is gone: its lock is taken over, its half-written checkpoint removed, and the
    # lock released at the end
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / ".last.pt.abc123.tmp").write_bytes(b"half a checkpoint")
    assert make_trainer(tmp_path).fit(max_steps=1)["step"] == 1
    assert not (tmp_path / ".train.lock").exists()
    assert not list((tmp_path / "checkpoints").glob("*.tmp"))


class InterruptingLoss(dummy.TinyLoss):
    """Raises KeyboardInterrupt inside the forward pass of the given call (a Ctrl-C mid-step)."""

    def __init__(self, at_call):
        super().__init__()
        self.calls, self.at_call = 0, at_call

    def forward(self, td):
        self.calls += 1
        if self.calls == self.at_call:
            raise KeyboardInterrupt
        return super().forward(td)


def test_keyboard_interrupt_mid_step_writes_checkpoint_and_resumes_exactly(tmp_path, reference):
    with pytest.raises(KeyboardInterrupt):
        make_trainer(tmp_path, loss=InterruptingLoss(at_call=6), checkpoint_every=4).fit()
    assert load_checkpoint(tmp_path / "checkpoints" / "last.pt")["step"] == 5  # not just the periodic one
    assert len(metrics(tmp_path)) == 5
    make_trainer(tmp_path, model_seed=7).fit(resume=True)
    _assert_same_run(tmp_path, reference)


def test_sigterm_to_a_training_process_writes_checkpoint_then_resumes_exactly(tmp_path, reference):
    script = Path(dummy.__file__)
    env = {**os.environ, "PYTHONPATH": str(Path.cwd())}
    proc = subprocess.Popen([sys.executable, str(script), str(tmp_path), "3", "0.05"], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    metrics_file = tmp_path / "metrics.jsonl"
    deadline = time.time() + 60
    while time.time() < deadline and proc.poll() is None:
        if metrics_file.exists() and len(metrics_file.read_text().splitlines()) >= 2:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGTERM, err.decode()[-2000:]
    step = load_checkpoint(tmp_path / "checkpoints" / "last.pt")["step"]
    assert 2 <= step < 9
    assert [r["step"] for r in metrics(tmp_path)] == list(range(1, step + 1))
    make_trainer(tmp_path, model_seed=5).fit(resume="auto")
    _assert_same_run(tmp_path, reference)


def test_data_loader_workers_do_not_change_the_run(tmp_path, reference):
    make_trainer(tmp_path, num_workers=2).fit()
    _assert_same_run(tmp_path, reference)


def test_run_dir_contents(tmp_path):
    seen = []

    def eval_fn(model, epoch):
        seen.append((model.training, torch.is_grad_enabled(), epoch))
        return {"AP@0.25": {"chair": 0.5}, "mAP@0.25": 0.5}

    torch.manual_seed(0)
    trainer = Trainer(dummy.make_model(), dummy.TinyLoss(), dummy.TinyScenes(10), dummy.collate,
                      dummy.tiny_config(epochs=3), tmp_path, eval_fn=eval_fn, eval_every_epochs=2,
                      resolved_config={"model": {"name": "tiny"}, "train": {"epochs": 3}})
    trainer.fit()
    assert seen == [(False, False, 1), (False, False, 2)]  # every 2 epochs and after the last
    assert [json.loads(line)["epoch"] for line in (tmp_path / "eval.jsonl").read_text().splitlines()] == [1, 2]
    assert json.loads((tmp_path / "eval" / "epoch_0002.json").read_text())["results"]["mAP@0.25"] == 0.5
    assert "name: tiny" in (tmp_path / "config.yaml").read_text()
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == [
        "epoch_0000.pt", "epoch_0001.pt", "epoch_0002.pt", "last.pt"]
    assert trainer.model.training


def test_refuses_to_overwrite_and_to_resume_nothing(tmp_path):
    make_trainer(tmp_path, epochs=1).fit()
    with pytest.raises(ValueError, match="already holds a checkpoint"):
        make_trainer(tmp_path, epochs=1).fit()
    with pytest.raises(CheckpointError, match="no such file"):
        make_trainer(tmp_path / "empty", epochs=1).fit(resume=True)
    with pytest.raises(CheckpointError, match="does not fit this model"):
        trainer = make_trainer(tmp_path, epochs=2)
        trainer.model[0].module.net[0] = torch.nn.Conv1d(4, 8, 1)
        trainer.load(tmp_path / "checkpoints" / "last.pt")


class NanLoss(dummy.TinyLoss):
    def forward(self, td):
        td = super().forward(td)
        td.set(("loss", "size"), torch.tensor(float("nan")))
        td.set(("loss", "total"), td["loss", "total"] + td["loss", "size"])
        return td


def test_non_finite_loss_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match=r"non-finite loss at step 0 \(epoch 0\): \{'size': nan"):
        make_trainer(tmp_path, loss=NanLoss()).fit()


class BrokenTelemetry:
    def __init__(self):
        self.metrics = []

    def publish_metrics(self, step, epoch, values):
        self.metrics.append((step, epoch, values["loss/total"]))
        raise RuntimeError("zenoh is down")

    def __getattr__(self, name):
        raise ConnectionError(name)


@pytest.mark.filterwarnings("ignore:telemetry")
def test_telemetry_failures_never_stop_training(tmp_path, reference):
    torch.manual_seed(0)
    telemetry = BrokenTelemetry()
    with pytest.warns(UserWarning, match="telemetry publish_metrics failed"):
        Trainer(dummy.make_model(), dummy.TinyLoss(), dummy.TinyScenes(10), dummy.collate, dummy.tiny_config(),
                tmp_path, telemetry=telemetry).fit()
    assert [(s, e) for s, e, _ in telemetry.metrics] == [(r["step"], r["epoch"]) for r in reference[0]]
    _assert_same_run(tmp_path, reference)


@pytest.mark.parametrize("field, value, message", [
    ("epochs", 0, "epochs must be an integer >= 1"),
    ("batch_size", 2.5, "batch_size must be an integer"),
    ("lr", float("nan"), "lr must be a finite number"),
    ("lr_decay", 1.5, "lr_decay must be a finite number in"),
    ("lr_decay_epochs", [80, -1], "lr_decay_epochs must be a list"),
    ("bn_momentum_min", 0.0, "bn_momentum_min"),
    ("grad_clip_norm", -1.0, "grad_clip_norm"),
    ("amp", "yes", "amp must be true or false"),
    ("device", "tpu", "device 'tpu'"),
    ("checkpoint_every", -1, "checkpoint_every must be an integer >= 0"),
    ("num_threads", -2, "num_threads must be an integer >= 0"),
])
def test_config_validation(field, value, message):
    with pytest.raises(ValueError, match=message):
        TrainConfig(**{field: value})


def test_config_from_dict():
    config = TrainConfig.from_dict({"epochs": 2, "lr_decay_epochs": [3, 1]})
    assert config.lr_decay_epochs == (1, 3) and config.to_dict()["lr_decay_epochs"] == [1, 3]
    with pytest.raises(ValueError, match=r"unknown TrainConfig keys \['lrr'\]"):
        TrainConfig.from_dict({"lrr": 1.0})


@pytest.mark.parametrize("amp", [False, True])
def test_a_detector_trains_in_float32_and_amp_on_cpu_only_runs_bf16_matmuls(tmp_path, amp):
    """amp=false: everything float32. amp=true: the forward's matmuls in bf16 (CPU autocast), but
    the weights, their gradients, the optimizer's state and the loss that is backpropagated stay
    float32."""
    from eon.experiment import build_dataset, build_model, load_experiment
    from eon.pipeline import make_collate
    from tests.detectors.tiny import TINY_OVERRIDES

    config = load_experiment("procedural_eon_votenet", [*TINY_OVERRIDES, "train.batch_size=2", f"train.amp={str(amp).lower()}",
                                                        "train.device=cpu", "train.epochs=1", "train.log_every=1"])
    detector, loss = build_model(config)
    seen, outputs, losses = [], [], []
    linear = next(m for m in detector.modules() if isinstance(m, torch.nn.Linear))
    linear.register_forward_hook(lambda module, args, out: seen.append(out.dtype))
    # what the detector wrote into the batch (the loss's input) and the losses it computed
    loss.register_forward_pre_hook(lambda module, args: outputs.append(
        {k: v.dtype for k, v in args[0].items(True, True) if v.is_floating_point()}))
    loss.register_forward_hook(lambda module, args, out: losses.append(
        {k: v.dtype for k, v in (out if out is not None else args[0])["loss"].items(True, True)}))
    trainer = Trainer(detector, loss, build_dataset(config.data, "train", train=True),
                      make_collate(config.data.max_objects), config.train, tmp_path)
    assert trainer.amp_dtype == (torch.bfloat16 if amp else None)
    assert trainer.fit(max_steps=2)["step"] == 2
    assert len(outputs) == len(losses) == 2 and len(seen) >= 2
    assert all(p.dtype == torch.float32 and torch.isfinite(p).all() for p in detector.parameters())
    grads = [p.grad for p in detector.parameters() if p.grad is not None]
    assert grads and {g.dtype for g in grads} == {torch.float32}
    state = [t for s in trainer.optimizer.state.values() for t in s.values() if torch.is_tensor(t) and t.numel() > 1]
    assert state and {t.dtype for t in state} == {torch.float32}
    assert all(step["total"] == torch.float32 for step in losses)
    if amp:
        assert set(seen) == {torch.bfloat16}  # the forward ran under bf16 autocast
        # every loss is computed in float32 from the bf16 forward (the orientation loss was bf16)
        assert all({k: d for k, d in step.items() if d != torch.float32} == {} for step in losses)
    else:
        assert set(seen) == {torch.float32}
        for step in outputs:
            assert {k: d for k, d in step.items() if d != torch.float32} == {}
        for step in losses:
            assert {k: d for k, d in step.items() if d != torch.float32} == {}
    rows = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [1, 2] and all(math.isfinite(r["loss/total"]) for r in rows)


def test_num_threads_sets_the_processes_torch_threads(tmp_path):
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        make_trainer(tmp_path / "a", epochs=1, num_threads=2).fit()
        assert torch.get_num_threads() == 2
        make_trainer(tmp_path / "b", epochs=1).fit()  # 0: left as it is
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the message of a torch without CUDA")
def test_cuda_on_a_torch_without_cuda_is_one_clear_error():
    from eon.train.trainer import resolve_device

    with pytest.raises(ValueError, match="no CUDA device"):
        resolve_device("cuda")
    assert resolve_device("auto").type == "cpu"
