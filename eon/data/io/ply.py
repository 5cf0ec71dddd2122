"""PLY vertices in plain numpy (no open3d): the reader of ScanNet's meshes, byte for byte what
`eon prepare scannet` caches. A user's .ply/.pcd clouds are read by open3d in
`eon.data.io.pointcloud` (16-bit and float colours, any element order), which this reader does
not attempt."""

from __future__ import annotations

from pathlib import Path

import numpy as np

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip


def read_ply_vertices(path) -> tuple[np.ndarray, np.ndarray | None]:
    """Vertices of a PLY file -> (xyz float32 [N,3], rgb uint8 [N,3] or None when absent).

    The vertex element must come first (as in every ScanNet mesh) unless the file is ascii.
    Raises ValueError naming the file for a bad header, missing x/y/z, or truncated data.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise ValueError(f"{path}: cannot read PLY file ({err.strerror or err})") from None
    end = raw.find(b"end_header")
    if not raw.startswith(b"ply") or end < 0:
        raise ValueError(f"{path}: not a PLY file (no 'ply' magic / 'end_header')")
    header = raw[:end].decode("ascii", errors="replace").splitlines()
    body_start = raw.index(b"\n", end) + 1
    fmt, elements = None, []  # elements: [name, count, [(prop name, dtype) or None for lists]]
    for line in header[1:]:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) >= 2:
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3:
            elements.append([words[1], _ply_int(words[2], path), []])
        elif words[0] == "property" and elements:
            if words[1] == "list":
                elements[-1][2].append(None)
            elif len(words) == 3 and words[1] in _PLY_TYPES:
                elements[-1][2].append((words[2], _PLY_TYPES[words[1]]))
            else:
                raise ValueError(f"{path}: unsupported PLY property line {line!r}")
        else:
            raise ValueError(f"{path}: malformed PLY header line {line!r}")
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise ValueError(f"{path}: PLY header has no 'vertex' element")
    _, count, props = elements[names.index("vertex")]
    if None in props:
        raise ValueError(f"{path}: list properties in the PLY vertex element are not supported")
    prop_names = [p[0] for p in props]
    for axis in "xyz":
        if axis not in prop_names:
            raise ValueError(f"{path}: PLY vertex element has no '{axis}' property")

    if fmt == "ascii":
        if names[0] != "vertex":
            raise ValueError(f"{path}: ascii PLY with elements before 'vertex' is not supported")
        lines = raw[body_start:].decode("ascii", errors="replace").splitlines()[:count]
        try:
            table = np.array([[float(v) for v in ln.split()[: len(props)]] for ln in lines], dtype=np.float64)
        except ValueError:
            raise ValueError(f"{path}: non-numeric value in the ascii PLY vertex data") from None
        if table.shape != (count, len(props)):
            raise ValueError(f"{path}: truncated PLY: header says {count} vertices, found {len(lines)} rows")
        columns = {name: table[:, i] for i, name in enumerate(prop_names)}
    elif fmt in ("binary_little_endian", "binary_big_endian"):
        if names[0] != "vertex":
            raise ValueError(f"{path}: binary PLY whose first element is not 'vertex' is not supported")
        order = "<" if fmt == "binary_little_endian" else ">"
        dtype = np.dtype([(name, order + t) for name, t in props])
        needed = count * dtype.itemsize
        if len(raw) - body_start < needed:
            raise ValueError(
                f"{path}: truncated PLY: {count} vertices need {needed} bytes, file has {len(raw) - body_start}"
            )
        table = np.frombuffer(raw, dtype=dtype, count=count, offset=body_start)
        columns = {name: table[name] for name in prop_names}
    else:
        raise ValueError(f"{path}: unsupported PLY format {fmt!r}")

    xyz = np.stack([columns[a] for a in "xyz"], axis=1).astype(np.float32)
    if not np.isfinite(xyz).all():
        raise ValueError(f"{path}: PLY vertices contain NaN/inf coordinates")
    rgb = None
    if all(c in columns for c in ("red", "green", "blue")):
        rgb = np.stack([columns[c] for c in ("red", "green", "blue")], axis=1).astype(np.uint8)
    return xyz, rgb


def _ply_int(word: str, path: Path) -> int:
    try:
        value = int(word)
    except ValueError:
        raise ValueError(f"{path}: bad element count {word!r} in PLY header") from None
    if value < 0:
        raise ValueError(f"{path}: negative element count {value} in PLY header")
    return value
