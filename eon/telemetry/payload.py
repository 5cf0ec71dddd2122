"""Telemetry payloads: what a training rank sends over zenoh, as bytes, and back.

Two encodings, never pickle:

- JSON (UTF-8) for small messages: config, metrics, eval, status.
- A binary envelope for arrays (the probe scene): ``b"EON1"``, a little-endian uint32 header
  length, a JSON header ``{"meta": {...}, "arrays": [{"name", "dtype", "shape"}, ...]}``, then
  the raw little-endian bytes of each array in header order.

Every ``decode_*``/``parse_*`` function validates what it reads and raises ``ValueError`` naming
the problem (and ``source``, e.g. the zenoh key) on malformed input, so a monitor can log and
skip a bad message instead of crashing.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Mapping
from typing import Any

import numpy as np

MAGIC = b"EON1"
_HEADER_LEN = struct.Struct("<I")
# Header length bound: a few hundred bytes in practice; anything huge is garbage.
MAX_HEADER_BYTES = 1 << 20
# Only plain numeric dtypes travel; "<" pins the byte order on the wire.
ALLOWED_DTYPES = ("<f4", "<f8", "<i4", "<i8", "|u1", "|b1")


# --------------------------------------------------------------------------- JSON


def encode_json(obj: Any, default=None) -> bytes:
    """JSON-encode ``obj`` (NaN/inf allowed: a diverged loss is worth reporting); ``default``
    as in ``json.dumps`` (``str`` shows paths and other objects in a config as text)."""
    try:
        return json.dumps(obj, separators=(",", ":"), default=default).encode("utf-8")
    except (TypeError, ValueError) as err:
        raise ValueError(f"telemetry payload is not JSON-serialisable: {err}") from err


def decode_json(data: bytes, source: str = "payload") -> dict:
    """Decode a JSON object (dict) from bytes; ``ValueError`` naming ``source`` otherwise."""
    try:
        obj = json.loads(bytes(data).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{source}: malformed JSON payload ({err})") from err
    if not isinstance(obj, dict):
        raise ValueError(f"{source}: expected a JSON object, got {type(obj).__name__}")
    return obj


# ----------------------------------------------------------------- binary arrays


def encode_arrays(meta: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> bytes:
    """Pack JSON ``meta`` and named numpy arrays into the binary envelope."""
    specs, blobs = [], []
    for name, arr in arrays.items():
        arr = np.asarray(arr)
        dtype = arr.dtype.newbyteorder("<") if arr.dtype.byteorder == ">" else arr.dtype
        if dtype.str not in ALLOWED_DTYPES:
            raise ValueError(f"array {name!r}: dtype {arr.dtype} not allowed in telemetry")
        arr = np.ascontiguousarray(arr, dtype=dtype)
        specs.append({"name": str(name), "dtype": dtype.str, "shape": list(arr.shape)})
        blobs.append(arr.tobytes())
    header = encode_json({"meta": dict(meta), "arrays": specs})
    return b"".join([MAGIC, _HEADER_LEN.pack(len(header)), header, *blobs])


def decode_arrays(data: bytes, source: str = "payload") -> tuple[dict, dict[str, np.ndarray]]:
    """Unpack the binary envelope into ``(meta, {name: array})`` (aligned, writable copies)."""
    data = bytes(data)
    start = len(MAGIC) + _HEADER_LEN.size
    if len(data) < start or data[: len(MAGIC)] != MAGIC:
        raise ValueError(f"{source}: not an EON array payload (bad magic or too short)")
    (header_len,) = _HEADER_LEN.unpack_from(data, len(MAGIC))
    if header_len > MAX_HEADER_BYTES or start + header_len > len(data):
        raise ValueError(f"{source}: header length {header_len} exceeds the payload")
    header = decode_json(data[start : start + header_len], source)
    meta, specs = header.get("meta"), header.get("arrays")
    if not isinstance(meta, dict) or not isinstance(specs, list):
        raise ValueError(f"{source}: header needs a 'meta' object and an 'arrays' list")
    offset, arrays = start + header_len, {}
    for spec in specs:
        if not isinstance(spec, dict):
            raise ValueError(f"{source}: array spec is not an object")
        name, dtype, shape = spec.get("name"), spec.get("dtype"), spec.get("shape")
        if not isinstance(name, str) or name in arrays:
            raise ValueError(f"{source}: array name missing or duplicated: {name!r}")
        if dtype not in ALLOWED_DTYPES:
            raise ValueError(f"{source}: array {name!r} has disallowed dtype {dtype!r}")
        if not isinstance(shape, list) or not all(
            isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape
        ):
            raise ValueError(f"{source}: array {name!r} has a bad shape {shape!r}")
        nbytes = math.prod(shape) * np.dtype(dtype).itemsize
        if offset + nbytes > len(data):
            raise ValueError(f"{source}: array {name!r} is truncated")
        flat = np.frombuffer(data, dtype=dtype, count=math.prod(shape), offset=offset)
        # A copy: the view may be misaligned (arrow/rerun refuse that) and would pin `data`.
        arrays[name] = flat.reshape(shape).copy()
        offset += nbytes
    if offset != len(data):
        raise ValueError(f"{source}: {len(data) - offset} trailing bytes after the arrays")
    return meta, arrays


# ------------------------------------------------------------------ message checks


MAX_INT = 2**53  # steps, epochs, counts: far beyond any run, and exact in a float and in rerun's int64


def check_int(value: Any, what: str, source: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 0 <= value <= MAX_INT:
        shown = repr(value) if len(repr(value)) <= 40 else repr(value)[:40] + "..."
        raise ValueError(f"{source}: {what} must be an integer in [0, 2^53], got {shown}")
    return int(value)


def check_scalars(
    values: Any, what: str, source: str = "payload", allow_none: bool = False
) -> dict[str, float | None]:
    """A flat ``{name: number}`` dict (names non-empty strings); returns it with float values.

    ``allow_none`` keeps ``None`` values (an AP undefined for a class without ground truth).
    """
    if not isinstance(values, Mapping):
        raise ValueError(f"{source}: {what} must be a dict of numbers, got {type(values).__name__}")
    out = {}
    for name, value in values.items():
        if not isinstance(name, str) or not name:
            raise ValueError(f"{source}: {what} name must be a non-empty string, got {name!r}")
        if hasattr(value, "item"):  # numpy / torch scalars; a multi-element array stays as is
            try:
                value = value.item()
            except (ValueError, RuntimeError):
                pass
        if value is None and allow_none:
            out[name] = None
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{source}: {what} {name!r} is not a number: {value!r}")
        out[name] = float(value)
    return out


def metrics_message(step: int, epoch: int, metrics: Mapping[str, Any]) -> dict:
    """Validated metrics message: ``{"step", "epoch", "metrics": {name: float}}``."""
    return {
        "step": check_int(step, "step", "metrics"),
        "epoch": check_int(epoch, "epoch", "metrics"),
        "metrics": check_scalars(metrics, "metric", "metrics"),
    }


def parse_metrics(data: bytes, source: str = "metrics") -> tuple[int, int, dict[str, float]]:
    """Bytes -> ``(step, epoch, metrics)``; ``ValueError`` if malformed."""
    msg = decode_json(data, source)
    return (
        check_int(msg.get("step"), "step", source),
        check_int(msg.get("epoch"), "epoch", source),
        check_scalars(msg.get("metrics"), "metric", source),
    )


def _check_eval_tree(values: Any, source: str) -> dict:
    """Eval results: numbers or None, or one level of nesting (``{"AP@0.25": {"chair": 0.6}}``),
    as :meth:`eon.eval.indoor.IndoorEvaluator.compute` returns them."""
    if not isinstance(values, Mapping):
        raise ValueError(f"{source}: eval results must be a dict, got {type(values).__name__}")
    out = {}
    for name, value in values.items():
        if isinstance(value, Mapping):
            out[name] = check_scalars(value, f"eval result {name!r}", source, allow_none=True)
        else:
            out.update(check_scalars({name: value}, "eval result", source, allow_none=True))
    return out


def flatten_eval(results: Mapping[str, Any], prefix: str = "") -> dict:
    """Join deeper nesting into ``/`` names, down to the one level eval messages allow:
    ``{"val": {"mAP@0.25": 0.4, "AP@0.25": {"chair": 0.6}}}`` (the trainer's per-split results)
    -> ``{"val/mAP@0.25": 0.4, "val/AP@0.25": {"chair": 0.6}}``."""
    if not isinstance(results, Mapping):
        raise ValueError(f"eval results must be a dict, got {type(results).__name__}")
    out = {}
    for name, value in results.items():
        if isinstance(value, Mapping) and any(isinstance(v, Mapping) for v in value.values()):
            out.update(flatten_eval(value, f"{prefix}{name}/"))
        else:
            out[f"{prefix}{name}"] = value
    return out


def eval_message(step: int, results: Mapping[str, Any]) -> dict:
    """Validated eval message: ``{"step", "results": {name: float | {class: float}}}``."""
    return {"step": check_int(step, "step", "eval"), "results": _check_eval_tree(results, "eval")}


def parse_eval(data: bytes, source: str = "eval") -> tuple[int, dict]:
    """Bytes -> ``(step, results)``; ``ValueError`` if malformed."""
    msg = decode_json(data, source)
    return check_int(msg.get("step"), "step", source), _check_eval_tree(msg.get("results"), source)


def parse_config(data: bytes, source: str = "config") -> dict:
    """Bytes -> the run's config dict (any JSON object)."""
    return decode_json(data, source)


def status_message(
    rank: int,
    world_size: int,
    step: int | None,
    epoch: int | None,
    checkpoint: str | None,
    metrics: Mapping[str, float],
    time: float,
) -> dict:
    """What a rank's status queryable answers."""
    return {
        "rank": rank,
        "world_size": world_size,
        "step": step,
        "epoch": epoch,
        "checkpoint": checkpoint,
        "metrics": dict(metrics),
        "time": time,
    }


def parse_status(data: bytes, source: str = "status") -> dict:
    """Bytes -> status dict with the keys of :func:`status_message`; ``ValueError`` if malformed."""
    msg = decode_json(data, source)
    for key in ("step", "epoch"):
        if msg.get(key) is not None:
            check_int(msg[key], key, source)
    if msg.get("checkpoint") is not None and not isinstance(msg["checkpoint"], str):
        raise ValueError(f"{source}: checkpoint must be a string path or null")
    msg["metrics"] = check_scalars(msg.get("metrics", {}), "metric", source)
    return msg


# ------------------------------------------------------------------- probe boxes

BOX_ARRAYS = ("points", "gt_boxes", "gt_labels", "pred_boxes", "pred_labels", "pred_scores")


def check_boxes(
    points: np.ndarray,
    gt_boxes: np.ndarray,
    gt_labels: np.ndarray,
    pred_boxes: np.ndarray,
    pred_labels: np.ndarray,
    pred_scores: np.ndarray,
    class_names: Any,
    source: str = "boxes",
) -> dict[str, np.ndarray]:
    """Validate a probe scene; returns the arrays with wire dtypes (float32 / int64).

    Shapes: points [P,3], gt_boxes [K,7], gt_labels [K], pred_boxes [D,7], pred_labels [D],
    pred_scores [D]; boxes ``(cx, cy, cz, dx, dy, dz, yaw)`` in the scene frame; labels index
    ``class_names``.
    """
    if not isinstance(class_names, (list, tuple)) or not all(
        isinstance(c, str) for c in class_names
    ):
        raise ValueError(f"{source}: class_names must be a list of strings")
    given = (points, gt_boxes, gt_labels, pred_boxes, pred_labels, pred_scores)
    given = dict(zip(BOX_ARRAYS, given))
    out = {}
    for name, value in given.items():
        try:
            out[name] = np.asarray(value, dtype=None if "labels" in name else np.float32)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{source}: {name} is not a numeric array ({err})") from err
    expect = {
        "points": (None, 3),
        "gt_boxes": (None, 7),
        "gt_labels": (out["gt_boxes"].shape[:1]),
        "pred_boxes": (None, 7),
        "pred_labels": (out["pred_boxes"].shape[:1]),
        "pred_scores": (out["pred_boxes"].shape[:1]),
    }
    for name, shape in expect.items():
        got = out[name].shape
        if len(got) != len(shape) or any(s is not None and s != g for s, g in zip(shape, got)):
            want = "[" + ",".join("N" if s is None else str(s) for s in shape) + "]"
            raise ValueError(f"{source}: {name} has shape {list(got)}, expected {want}")
        if name in ("points", "gt_boxes", "pred_boxes", "pred_scores"):
            if not np.isfinite(out[name]).all():
                raise ValueError(f"{source}: {name} contains NaN or inf")
    for name in ("gt_labels", "pred_labels"):
        labels = out[name]
        if labels.size and (labels.dtype.kind not in "iu"):
            raise ValueError(f"{source}: {name} must be integers, got dtype {labels.dtype}")
        labels = labels.astype(np.int64)
        bad = (labels < 0) | (labels >= len(class_names))
        if bad.any():
            raise ValueError(
                f"{source}: {name} has class index {int(labels[bad][0])} outside "
                f"[0, {len(class_names)}) (unknown class)"
            )
        out[name] = labels
    return out


def boxes_payload(
    step: int,
    points: np.ndarray,
    gt_boxes: np.ndarray,
    gt_labels: np.ndarray,
    pred_boxes: np.ndarray,
    pred_labels: np.ndarray,
    pred_scores: np.ndarray,
    class_names: list[str],
) -> bytes:
    """Validate and encode a probe scene (see :func:`check_boxes`) into the binary envelope."""
    arrays = check_boxes(
        points, gt_boxes, gt_labels, pred_boxes, pred_labels, pred_scores, class_names
    )
    meta = {"step": check_int(step, "step", "boxes"), "class_names": list(class_names)}
    return encode_arrays(meta, arrays)


def parse_boxes(data: bytes, source: str = "boxes") -> tuple[int, list[str], dict[str, np.ndarray]]:
    """Bytes -> ``(step, class_names, arrays)`` with the arrays of :data:`BOX_ARRAYS`."""
    meta, arrays = decode_arrays(data, source)
    missing = [name for name in BOX_ARRAYS if name not in arrays]
    if missing:
        raise ValueError(f"{source}: probe scene lacks arrays {missing}")
    step = check_int(meta.get("step"), "step", source)
    names = meta.get("class_names")
    checked = check_boxes(*(arrays[name] for name in BOX_ARRAYS), names, source=source)
    return step, list(names), checked
