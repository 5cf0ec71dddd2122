"""Run a detector exported by `eon export` with torch alone.

    python export_runner.py MODEL.pt2 CLOUD [--labels DIR] [--score-threshold 0.3]

This file imports only torch, numpy and the standard library: copy it beside the ``.pt2`` onto a
machine without EON. It does what `eon predict` does around the detector, with the same
functions where EON has them (`resample_index` is what `ResamplePoints` draws, `write_labels`
what ``eon predict --labels`` writes):

1. read the cloud: ``.ply`` (ascii or binary, the vertex element first; ``x y z``, optional
   ``red green blue`` uchar or float: a subset of what EON's PLY reader takes) or ``.npy``
   (float [N, 3+F]), in the scene frame (z up, metres);
2. resample it to the model's ``num_points`` with the model's seed (`resample_index`);
3. run the program: (points [P,3], features [P,F]) -> boxes [D,7], scores [D], labels [D],
   mask [D], post-processing (class-aware 3D NMS) included, kept rows first by descending score;
4. keep the rows of ``mask`` scoring at least ``--score-threshold`` and print them, or write
   ``DIR/<cloud stem>.txt``, one ``CLASS CX CY CZ DX DY DZ YAW SCORE`` line a box (centre, full
   sizes, yaw counter-clockwise about +z from x).

The program's metadata (classes, ``num_points``, seed, the feature columns it takes, frame) is
the JSON file `METADATA` stored inside the ``.pt2``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import torch

METADATA = "eon_export.json"  # the extra file of the .pt2 that `eon export` writes
PREDICTIONS_HEADER = "# eon predict:"  # first line of every label file `eon predict` writes
CHECKSUM_MARK = "; content sha1 "  # ends the header line of a label file written with checksum=True


def resample_index(total: int, num_points: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """long [num_points]: a random subset of ``range(total)`` without replacement, or, when
    ``total < num_points``, every index plus random repeats, shuffled (``generator`` None: torch's
    global one)."""
    if total >= num_points:
        return torch.randperm(total, generator=generator)[:num_points]
    extra = torch.randint(total, (num_points - total,), generator=generator)
    index = torch.cat([torch.arange(total), extra])
    return index[torch.randperm(num_points, generator=generator)]


def label_text(boxes, labels, classes, scores=None, header: str | None = None, checksum: bool = False) -> str:
    """A label file's text: one ``CLASS CX CY CZ DX DY DZ YAW [SCORE]`` line per box [K,7] with
    class indices ``labels`` [K] (and ``scores`` [K]); ``header`` (without ``#``) first as a
    comment, ending with the box lines' hash (`CHECKSUM_MARK`) when ``checksum``, so
    `written_unchanged` can tell later whether anyone edited them."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 7)
    labels = np.asarray(labels, np.int64).reshape(-1)
    lines = []
    for k, (box, label) in enumerate(zip(boxes.tolist(), labels.tolist())):
        line = " ".join([classes[label], *(f"{v:.6f}" for v in box)])
        lines.append(line if scores is None else f"{line} {float(scores[k]):.9g}")  # 9 digits: float32 exactly
    body = "".join(f"{line}\n" for line in lines)
    if checksum:
        header = f"{header or ''}{CHECKSUM_MARK}{hashlib.sha1(body.encode()).hexdigest()}"
    return (f"# {header}\n" if header else "") + body


def write_labels(path, boxes, labels, classes, scores=None, header: str | None = None, checksum: bool = False
                 ) -> Path:
    """Write `label_text` to ``path`` (its folder created); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(label_text(boxes, labels, classes, scores, header, checksum))
    return path


def predictions_header(frame: str, input_path, model: str) -> str:
    """The header line (without ``#``) of a predictions label file; ``model``: "checkpoint PATH" or "program PATH"."""
    return f"{PREDICTIONS_HEADER[2:]} CLASS CX CY CZ DX DY DZ YAW SCORE; frame: {frame}; input {input_path}; {model}"


def written_unchanged(path) -> bool:
    """Whether the label file ``path`` still holds exactly what `write_labels(..., checksum=True)`
    wrote: its header's hash matches the lines below it (False for any edit, or no hash)."""
    data = Path(path).read_bytes()
    first, _, body = data.partition(b"\n")
    mark = CHECKSUM_MARK.encode()
    if mark not in first:
        return False
    return first.rsplit(mark, 1)[1].strip().decode("ascii", "replace") == hashlib.sha1(body).hexdigest()


def refuse_overwriting_labels(path) -> None:
    """ValueError when ``path`` exists and was not written by `eon predict` (ground truth, say) or
    was edited since."""
    path = Path(path)
    if path.exists():
        with open(path, encoding="utf-8", errors="replace") as f:
            first = f.readline()
        if not first.startswith(PREDICTIONS_HEADER):
            raise ValueError(f"{path} exists and was not written by eon predict (labels?): refusing to overwrite "
                             "it; give --labels another folder")
        if not written_unchanged(path):
            raise ValueError(f"{path} was edited since eon predict wrote it (its lines no longer match the hash in "
                             "its header): refusing to overwrite the edits; give --labels another folder, or "
                             "delete the file to predict it again")


_PLY_TYPES = {"char": "i1", "uchar": "u1", "short": "i2", "ushort": "u2", "int": "i4", "uint": "u4",
              "float": "f4", "double": "f8", "int8": "i1", "uint8": "u1", "int16": "i2", "uint16": "u2",
              "int32": "i4", "uint32": "u4", "float32": "f4", "float64": "f8"}


def read_cloud(path) -> tuple[np.ndarray, np.ndarray | None]:
    """A ``.npy`` [N, 3+F] or ``.ply`` cloud -> (points float32 [N,3], features float32 [N,F] or None).

    PLY: ascii or binary, the vertex element first, features its ``red green blue`` as uchar / 255
    or float clipped to [0,1] (what EON's reader gives for these; other files: use EON's reader
    and save a .npy)."""
    path = Path(path)
    if path.suffix.lower() == ".npy":
        data = np.load(path, allow_pickle=False)
        if data.ndim != 2 or data.shape[1] < 3:
            raise ValueError(f"{path}: expected an array [N, >=3], got {list(data.shape)}")
        data = data.astype(np.float32)
        return np.ascontiguousarray(data[:, :3]), (np.ascontiguousarray(data[:, 3:]) if data.shape[1] > 3 else None)
    if path.suffix.lower() != ".ply":
        raise ValueError(f"{path}: the runner reads .ply and .npy clouds")
    with open(path, "rb") as f:
        header = []
        while not header or header[-1] != ["end_header"]:
            line = f.readline()
            if not line:
                raise ValueError(f"{path}: not a PLY file (no end_header)")
            header.append(line.decode("ascii", "replace").split())
        elements = [[words[1], int(words[2]), []] for words in header if words[:1] == ["element"]]
        if header[0] != ["ply"] or not elements or elements[0][0] != "vertex":
            raise ValueError(f"{path}: the runner reads PLY files whose first element is 'vertex'")
        for words in header:  # the vertex element's properties come before the next element line
            if words[:1] == ["element"] and words[1] != "vertex":
                break
            if words[:1] == ["property"]:
                if words[1] == "list" or words[1] not in _PLY_TYPES:
                    raise ValueError(f"{path}: unsupported PLY vertex property {' '.join(words)!r}")
                elements[0][2].append((words[2], _PLY_TYPES[words[1]]))
        fmt = next((words[1] for words in header if words[:1] == ["format"]), None)
        count, props = elements[0][1], elements[0][2]
        if fmt == "ascii":
            rows = [f.readline().split() for _ in range(count)]
            if any(len(row) != len(props) for row in rows):
                raise ValueError(f"{path}: ascii PLY rows short of the {len(props)} values the header declares")
            table = np.array(rows, dtype=np.float64).reshape(count, len(props))
            columns = {name: table[:, i].astype(kind) for i, (name, kind) in enumerate(props)}
        elif fmt in ("binary_little_endian", "binary_big_endian"):
            order = "<" if fmt == "binary_little_endian" else ">"
            dtype = np.dtype([(name, order + kind) for name, kind in props])
            body = f.read(count * dtype.itemsize)
            if len(body) < count * dtype.itemsize:
                raise ValueError(f"{path}: truncated PLY (fewer vertices than the header says)")
            table = np.frombuffer(body, dtype=dtype)
            columns = {name: table[name].astype(kind) for name, kind in props}
        else:
            raise ValueError(f"{path}: unknown PLY format {fmt!r}")
    if not all(axis in columns for axis in "xyz"):
        raise ValueError(f"{path}: PLY vertex element has no x, y, z")
    points = np.stack([columns[axis] for axis in "xyz"], axis=1).astype(np.float32)
    if not all(c in columns for c in ("red", "green", "blue")):
        return points, None
    rgb = np.stack([columns[c] for c in ("red", "green", "blue")], axis=1)
    if rgb.dtype == np.uint8:
        return points, (rgb / 255.0).astype(np.float32)
    if rgb.dtype.kind != "f":
        raise ValueError(f"{path}: PLY colours of type {rgb.dtype} (the runner reads uchar or float)")
    return points, np.clip(rgb, 0.0, 1.0).astype(np.float32)


def load_program(path) -> tuple[torch.nn.Module, dict]:
    """(the program as a callable module, its metadata) of a ``.pt2`` written by `eon export`."""
    extra = {METADATA: ""}
    program = torch.export.load(str(path), extra_files=extra)
    if not extra[METADATA]:
        raise ValueError(f"{path}: no {METADATA} inside: not written by eon export")
    return program.module(), json.loads(extra[METADATA])


FEATURE_COLUMNS = {"none": 0, "rgb": 3, "intensity": 1}  # what a model takes after x y z, by kind


def model_features(kind: str, features, count: int, source: str = "<cloud>") -> torch.Tensor:
    """The feature columns a model of feature ``kind`` takes, float32 [count, FEATURE_COLUMNS[kind]],
    from a cloud's features [count,F] or None: none (geometry only: [count,0]), the first 3 as RGB in
    [0,1] (a colour model), or the first as the intensity (an outdoor model)."""
    if kind == "none":
        return torch.zeros(count, 0)
    width = np.shape(features)[-1] if features is not None else 0
    if kind == "intensity" and width < 1:
        raise ValueError(f"{source}: the model takes a per-point intensity but the cloud has no feature column "
                         "(a KITTI .bin needs --features 1)")
    if kind == "rgb" and width < 3:
        raise ValueError(f"{source}: the model uses colour (data.use_color) but the cloud has no RGB")
    features = torch.as_tensor(features, dtype=torch.float32)[:, :FEATURE_COLUMNS[kind]]
    if kind == "rgb" and features.numel() and (features.min() < 0 or features.max() > 1):
        raise ValueError(f"{source}: RGB features must be in [0, 1] (first 3 feature columns)")
    return features


def program_inputs(meta: dict, points, features=None, source: str = "<cloud>") -> tuple[torch.Tensor, torch.Tensor]:
    """A cloud, points [N,3] (scene frame) and features [N,F] or None, as the program takes it:
    (points [P,3], features [P, meta["features"]]), resampled to P = ``meta["num_points"]`` with
    ``meta["seed"]``, the draw `eon predict` makes."""
    points = torch.as_tensor(points, dtype=torch.float32)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise ValueError(f"{source}: points must be a non-empty [N,3] array, got {list(points.shape)}")
    if not torch.isfinite(points).all():
        raise ValueError(f"{source}: the cloud has NaN/inf coordinates")
    features = model_features(meta["feature_kind"], features, len(points), source)
    index = resample_index(len(points), meta["num_points"], torch.Generator().manual_seed(meta["seed"]))
    return points[index], features[index]


@torch.no_grad()
def detect(program, meta: dict, points, features=None, score_threshold: float = 0.0, source: str = "<cloud>") -> dict:
    """`eon predict`'s detections in one cloud, by the exported program: points [N,3] (scene
    frame), features [N,F] or None -> {"boxes" [D,7], "scores" [D], "labels" long [D]}, by
    descending score, those scoring at least ``score_threshold``."""
    out = program(*program_inputs(meta, points, features, source))
    keep = out["mask"] & (out["scores"] >= score_threshold)
    return {"boxes": out["boxes"][keep], "scores": out["scores"][keep], "labels": out["labels"][keep]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="run a detector exported by `eon export` (torch only)")
    parser.add_argument("program", help="the .pt2 file")
    parser.add_argument("cloud", help=".ply or .npy point cloud (scene frame: z up, metres)")
    parser.add_argument("--labels", default=None, help="write <cloud stem>.txt into this folder instead of printing")
    parser.add_argument("--score-threshold", type=float, default=0.3)
    args = parser.parse_args(argv)
    path = None if args.labels is None else Path(args.labels) / f"{Path(args.cloud).stem}.txt"
    try:
        if path is not None:
            refuse_overwriting_labels(path)  # before any work
        program, meta = load_program(args.program)
        points, features = read_cloud(args.cloud)
        found = detect(program, meta, points, features, args.score_threshold, source=args.cloud)
        header = predictions_header(meta["frame"], args.cloud, f"program {args.program}")
        labels = (found["boxes"], found["labels"], meta["classes"], found["scores"])
        if path is None:
            print(label_text(*labels, header=header, checksum=True), end="")
            return 0
        write_labels(path, *labels, header=header, checksum=True)
    except (ValueError, OSError) as err:
        print(f"export_runner: error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {path} ({len(found['boxes'])} boxes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
