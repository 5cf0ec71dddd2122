"""Training checkpoints: atomic writes, loads with ``torch.load(weights_only=True)``.

A checkpoint is a plain dict of tensors, numbers, strings, lists and dicts (no pickled objects),
so it loads with ``weights_only=True``. Its keys (written by `eon.train.trainer.Trainer`):

- ``format``: ``"eon.train/1"``
- ``step``: optimizer steps done; ``epoch``: the epoch in progress; ``batch_in_epoch``: batches of
  that epoch already done (0 at an epoch boundary)
- ``model``, ``optimizer``, ``scaler`` (AMP grad scaler or None): ``state_dict()`` s
- ``train_config``: the `TrainConfig` as a dict; ``world_size``
- ``seed``: every random stream of the run is re-derived from (seed, step / epoch, index, rank),
  so together with ``step`` this is the complete RNG state of the run (see trainer.py).
- ``elapsed_s``: wall-clock seconds the run has trained so far, over all its sessions (absent in
  checkpoints older than it)
"""

from __future__ import annotations

import json
import os
import tempfile
import warnings
from pathlib import Path

import torch

FORMAT = "eon.train/1"
REQUIRED_KEYS = ("format", "step", "epoch", "batch_in_epoch", "model", "optimizer")


class CheckpointError(ValueError):
    """A checkpoint file is missing, unreadable, or not an EON training checkpoint."""


def save_checkpoint(path: str | os.PathLike, state: dict) -> Path:
    """Write ``state`` to ``path`` atomically and return the path.

    The bytes go to a temporary file in the same directory which then replaces ``path``
    (``os.replace``), so a crash during the save leaves the previous checkpoint intact.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)
    return path


def load_checkpoint(path: str | os.PathLike, map_location="cpu") -> dict:
    """Load a checkpoint written by `save_checkpoint` (``weights_only=True``).

    Raises `CheckpointError` naming the file when it is missing, truncated, or lacks keys.
    """
    path = Path(path)
    if path.is_dir():
        raise CheckpointError(f"checkpoint {path}: is a directory, not a checkpoint file (e.g. {path / 'checkpoints' / 'last.pt'})")
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path}: no such file")
    try:
        with warnings.catch_warnings():  # torch's warnings about foreign files restate the error
            warnings.simplefilter("ignore")
            state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # truncated file, foreign pickle, ...
        raise CheckpointError(f"checkpoint {path}: {_unreadable_reason(exc)}") from None
    if not isinstance(state, dict):
        raise CheckpointError(f"checkpoint {path}: expected a dict, got {type(state).__name__}")
    missing = [k for k in REQUIRED_KEYS if k not in state]
    if missing:
        raise CheckpointError(f"checkpoint {path}: missing keys {missing}")
    if state["format"] != FORMAT:
        raise CheckpointError(f"checkpoint {path}: format {state['format']!r}, expected {FORMAT!r}")
    return state


def model_differences(saved: dict, asked: dict) -> list[str]:
    """'model.KEY is A in the checkpoint, B asked' for each top-level ``model`` setting of two
    experiment dicts (a checkpoint's ``config`` and the one asked for) that differs.

    ``model.kpconv.impl`` is left out: it picks how the KPConv contraction is computed (same
    results and parameters), so a run resumes under either, as do checkpoints older than it."""
    def plain(config):  # tuples -> lists etc., as in config.yaml
        model = json.loads(json.dumps((config or {}).get("model", {}), default=str))
        if isinstance(model.get("kpconv"), dict):
            model["kpconv"].pop("impl", None)
        return model

    saved, asked = plain(saved), plain(asked)
    return [f"model.{key} is {saved[key]!r} in the checkpoint, {asked.get(key)!r} asked"
            for key in sorted(saved) if key in asked and saved[key] != asked[key]]


def _unreadable_reason(exc: Exception) -> str:
    """One line on why torch.load failed, without torch's advice to unpickle untrusted code."""
    text = str(exc)
    if "Unsupported global" in text:
        return ("holds Python objects beyond tensors and plain values (not an EON checkpoint; "
                "EON never unpickles arbitrary objects)")
    if "Weights only load failed" in text:
        return "is not a torch checkpoint (its bytes do not unpickle)"
    if isinstance(exc, (EOFError, RuntimeError)) and ("zip" in text.lower() or "EOF" in text or not text):
        return "is truncated or not a torch file (an interrupted copy? the run's epoch_*.pt files are kept intact)"
    first = text.strip().splitlines()[0] if text.strip() else ""
    return f"cannot be read ({type(exc).__name__}: {first[:200]})"


def _fsync_dir(directory: Path) -> None:
    """Make the rename durable (best effort: not every filesystem allows fsync on a directory)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
