"""Telemetry payloads: round trips, and malformed input rejected with a clear ValueError."""

import json
import math
import struct

import numpy as np
import pytest
import torch

from eon.telemetry import payload
from eon.telemetry.config import TelemetryConfig

CLASSES = ["chair", "table", "sofa"]


def _scene(rng, p=50, k=3, d=4):
    boxes = lambda n: np.concatenate(  # noqa: E731
        [rng.normal(size=(n, 3)), rng.uniform(0.2, 2, (n, 3)), rng.uniform(-3, 3, (n, 1))], 1
    )
    return dict(
        points=rng.normal(size=(p, 3)).astype(np.float32),
        gt_boxes=boxes(k),
        gt_labels=rng.integers(0, 3, k),
        pred_boxes=boxes(d),
        pred_labels=rng.integers(0, 3, d),
        pred_scores=rng.uniform(size=d),
    )


def test_array_envelope_round_trip_all_dtypes():
    arrays = {
        "f4": np.arange(12, dtype=np.float32).reshape(3, 4),
        "f8": np.array([math.pi, -0.0, np.inf]),
        "i8": np.array([[-(2**40)], [7]], dtype=np.int64),
        "i4": np.zeros((0, 5), dtype=np.int32),
        "u1": np.array([0, 255], dtype=np.uint8),
        "b1": np.array([True, False]),
        "big": np.arange(3, dtype=">f4"),  # big-endian input travels as little-endian
    }
    meta, back = payload.decode_arrays(payload.encode_arrays({"step": 3, "x": [1]}, arrays))
    assert meta == {"step": 3, "x": [1]}
    assert list(back) == list(arrays)
    for name, arr in arrays.items():
        assert back[name].shape == arr.shape
        np.testing.assert_array_equal(back[name], arr)
    assert back["big"].dtype.str == "<f4"


def test_boxes_round_trip_exact():
    scene = _scene(np.random.default_rng(0))
    data = payload.boxes_payload(12, **scene, class_names=CLASSES)
    step, names, back = payload.parse_boxes(data)
    assert step == 12 and names == CLASSES
    for key, value in scene.items():
        want = value.astype(np.int64 if "labels" in key else np.float32)
        np.testing.assert_array_equal(back[key], want)
        assert back[key].dtype == want.dtype


def test_empty_scene_round_trips():
    empty = dict(
        points=np.zeros((0, 3)),
        gt_boxes=np.zeros((0, 7)),
        gt_labels=[],
        pred_boxes=np.zeros((0, 7)),
        pred_labels=[],
        pred_scores=[],
    )
    _, _, back = payload.parse_boxes(payload.boxes_payload(0, **empty, class_names=CLASSES))
    assert back["points"].shape == (0, 3) and back["pred_labels"].shape == (0,)


def test_json_messages_round_trip():
    msg = payload.metrics_message(5, 1, {"loss": torch.tensor(0.25), "lr": np.float64(1e-3)})
    assert payload.parse_metrics(payload.encode_json(msg)) == (5, 1, {"loss": 0.25, "lr": 1e-3})
    nan = payload.parse_metrics(payload.encode_json(payload.metrics_message(1, 0, {"l": math.nan})))
    assert math.isnan(nan[2]["l"])  # a diverged loss is reported, not refused
    results = {"mAP@0.25": 0.5, "AP@0.25": {"chair": 0.75, "sofa": None}, "AR@0.25": None}
    msg = payload.eval_message(9, results)
    assert payload.parse_eval(payload.encode_json(msg)) == (9, results)
    status = payload.status_message(1, 2, 10, 0, "/tmp/c.pt", {"loss": 1.0}, 123.0)
    assert payload.parse_status(payload.encode_json(status)) == status


@pytest.mark.parametrize(
    "data, match",
    [
        (b"", "bad magic"),
        (b"PKL1" + bytes(20), "bad magic"),
        (payload.MAGIC + struct.pack("<I", 10**9), "header length"),
        (payload.MAGIC + struct.pack("<I", 3) + b"\xff\xfe\xfd", "malformed JSON"),
        (payload.MAGIC + struct.pack("<I", 2) + b"[]", "expected a JSON object"),
    ],
)
def test_malformed_envelope(data, match):
    with pytest.raises(ValueError, match=match):
        payload.decode_arrays(data, "eon/r/0/boxes")


def _envelope(specs, body=b"", meta=None):
    header = json.dumps({"meta": meta or {}, "arrays": specs}).encode()
    return payload.MAGIC + struct.pack("<I", len(header)) + header + body


@pytest.mark.parametrize(
    "data, match",
    [
        (_envelope([{"name": "a", "dtype": "|O", "shape": [1]}], bytes(8)), "disallowed dtype"),
        (_envelope([{"name": "a", "dtype": "<f4", "shape": [-1]}]), "bad shape"),
        (_envelope([{"name": "a", "dtype": "<f4", "shape": [4]}], bytes(8)), "truncated"),
        (_envelope([{"name": "a", "dtype": "<f4", "shape": [1]}], bytes(8)), "trailing"),
        (_envelope([{"name": "a", "dtype": "<f4", "shape": [0]}] * 2), "duplicated"),
        (_envelope("x"), "'arrays' list"),
    ],
)
def test_malformed_array_specs(data, match):
    with pytest.raises(ValueError, match=match):
        payload.decode_arrays(data, "eon/r/0/boxes")


def test_malformed_error_names_source():
    with pytest.raises(ValueError, match="eon/run1/3/boxes"):
        payload.decode_arrays(b"junk", "eon/run1/3/boxes")


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(points=np.zeros((5, 2))), "points has shape"),
        (dict(gt_labels=[0]), "gt_labels has shape"),
        (dict(pred_scores=[0.1]), "pred_scores has shape"),
        (dict(pred_labels=[0, 1, 3, 0]), "unknown class"),
        (dict(gt_labels=[0, -1, 0]), "unknown class"),
        (dict(gt_labels=[0.5, 1, 0]), "must be integers"),
        (dict(points=np.full((5, 3), np.nan)), "NaN or inf"),
        (dict(pred_boxes=np.full((4, 7), np.inf)), "NaN or inf"),
        (dict(points=[["a", "b", "c"]]), "not a numeric array"),
    ],
)
def test_bad_probe_scene(change, match):
    scene = {**_scene(np.random.default_rng(1)), **change}
    with pytest.raises(ValueError, match=match):
        payload.boxes_payload(0, **scene, class_names=CLASSES)


def test_parse_boxes_rejects_missing_arrays_and_bad_meta():
    scene = _scene(np.random.default_rng(2))
    without = {k: v for k, v in scene.items() if k != "pred_scores"}
    with pytest.raises(ValueError, match="lacks arrays"):
        payload.parse_boxes(payload.encode_arrays({"step": 0, "class_names": CLASSES}, without))
    with pytest.raises(ValueError, match="class_names"):
        payload.parse_boxes(payload.encode_arrays({"step": 0, "class_names": "chair"}, scene))
    with pytest.raises(ValueError, match="step"):
        payload.parse_boxes(payload.encode_arrays({"step": -2, "class_names": CLASSES}, scene))


@pytest.mark.parametrize(
    "data, match",
    [
        (b'{"step": 1, "epoch": 0, "metrics": {"loss": "high"}}', "not a number"),
        (b'{"step": 1.5, "epoch": 0, "metrics": {}}', "step must be"),
        (b'{"step": 1, "epoch": true, "metrics": {}}', "epoch must be"),
        (b'{"step": 1, "epoch": 0, "metrics": [1]}', "dict of numbers"),
        (b'{"step": 1, "epoch": 0, "metrics": {"": 1}}', "non-empty string"),
        (b"[1, 2]", "JSON object"),
        (b"{not json", "malformed JSON"),
    ],
)
def test_malformed_metrics(data, match):
    with pytest.raises(ValueError, match=match):
        payload.parse_metrics(data, "eon/r/0/metrics")


def test_malformed_eval_and_status():
    with pytest.raises(ValueError, match="not a number"):
        payload.parse_eval(b'{"step": 1, "results": {"AP": {"chair": {"x": 1}}}}')
    with pytest.raises(ValueError, match="checkpoint"):
        payload.parse_status(b'{"step": 1, "checkpoint": 3}')


def test_config_validation():
    assert TelemetryConfig.from_dict({"run": "exp-1.a", "probe_every": 0}).probe_every == 0
    bad = [
        ({"run": "a/b"}, "run name"),
        ({"run": "*"}, "run name"),
        ({"listen": "tcp/127.0.0.1:7447"}, "list of endpoints"),
        ({"connect": ["127.0.0.1:7447"]}, "bad endpoint"),
        ({"connect": ["tcp/127.0.0.1:99999"]}, "port 99999, outside 0-65535"),
        ({"listen": ["udp/127.0.0.1:70000"]}, "port 70000"),
        ({"queue_size": 0}, "queue_size"),
        ({"probe_every": -1}, "probe_every"),
        ({"enabled": "yes"}, "enabled"),
        ({"verbose": True}, "unknown telemetry settings"),
    ]
    for values, match in bad:
        with pytest.raises(ValueError, match=match):
            TelemetryConfig.from_dict(values)
    cfg = TelemetryConfig(probe_every=10)
    assert cfg.should_probe(20) and not cfg.should_probe(21)
    assert not TelemetryConfig(enabled=False).should_probe(0)


@pytest.mark.parametrize("pad", range(8))
def test_decoded_arrays_are_aligned_and_writable(pad):
    # The header length varies with the meta; rerun/arrow reject misaligned buffers (a panic),
    # so decoded arrays must not be raw views into the message at an odd offset.
    data = payload.encode_arrays({"pad": "x" * pad}, {"a": np.arange(6.0), "b": np.arange(3)})
    _, arrays = payload.decode_arrays(data)
    for arr in arrays.values():
        assert arr.flags.aligned and arr.flags.writeable
        assert arr.ctypes.data % arr.dtype.itemsize == 0
