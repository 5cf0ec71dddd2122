import os

import pytest
import torch

from eon.train.checkpoint import FORMAT, CheckpointError, load_checkpoint, save_checkpoint


def _state(step: int) -> dict:
    model = torch.nn.Linear(3, 2)
    opt = torch.optim.Adam(model.parameters())
    model(torch.randn(4, 3)).sum().backward()
    opt.step()
    return {"format": FORMAT, "step": step, "epoch": 0, "batch_in_epoch": step, "model": model.state_dict(),
            "optimizer": opt.state_dict(), "train_config": {"lr_decay_epochs": [1, 2]}, "scaler": None}


def test_round_trip_loads_with_weights_only(tmp_path):
    state = _state(3)
    path = save_checkpoint(tmp_path / "ck" / "last.pt", state)
    raw = torch.load(path, weights_only=True)  # no arbitrary objects inside
    assert raw["step"] == 3
    loaded = load_checkpoint(path)
    for key, value in state["model"].items():
        assert torch.equal(loaded["model"][key], value)
    assert loaded["optimizer"]["state"][0]["exp_avg"].equal(state["optimizer"]["state"][0]["exp_avg"])


def test_crash_during_save_keeps_previous_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "last.pt"
    save_checkpoint(path, _state(1))
    real_save = torch.save

    def crashing_save(obj, f, *args, **kwargs):
        f.write(b"half a checkpoint")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", crashing_save)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(path, _state(2))
    monkeypatch.setattr(torch, "save", real_save)
    assert load_checkpoint(path)["step"] == 1
    assert os.listdir(tmp_path) == ["last.pt"]  # no temp file left behind


def test_bad_files_raise_checkpoint_error_naming_the_file(tmp_path):
    with pytest.raises(CheckpointError, match="missing.pt: no such file"):
        load_checkpoint(tmp_path / "missing.pt")
    with pytest.raises(CheckpointError, match="is a directory, not a checkpoint file"):
        load_checkpoint(tmp_path)
    truncated = tmp_path / "truncated.pt"
    save_checkpoint(truncated, _state(1))
    truncated.write_bytes(truncated.read_bytes()[:100])
    with pytest.raises(CheckpointError, match="truncated.pt: is truncated or not a torch file"):
        load_checkpoint(truncated)
    noise = tmp_path / "noise.pt"
    noise.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(CheckpointError, match="noise.pt: is not a torch checkpoint") as err:
        load_checkpoint(noise)
    assert "weights_only" not in str(err.value)  # torch's advice to unpickle anyway stays out
    foreign = tmp_path / "foreign.pt"
    torch.save({"model": __import__("argparse").Namespace(a=1)}, foreign)
    with pytest.raises(CheckpointError, match="foreign.pt: holds Python objects beyond tensors") as err:
        load_checkpoint(foreign)
    assert "weights_only" not in str(err.value)
    partial = save_checkpoint(tmp_path / "partial.pt", {"format": FORMAT, "step": 1})
    with pytest.raises(CheckpointError, match=r"partial.pt: missing keys \['epoch'"):
        load_checkpoint(partial)
    foreign = save_checkpoint(tmp_path / "foreign.pt", {**_state(1), "format": "other/3"})
    with pytest.raises(CheckpointError, match="foreign.pt: format 'other/3'"):
        load_checkpoint(foreign)
    assert issubclass(CheckpointError, ValueError)
