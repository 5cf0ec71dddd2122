"""The repository's one PLY reader, in plain numpy: the vertices of ScanNet's meshes (what
`eon prepare scannet` caches) and of a user's .ply clouds (`eon.data.io.pointcloud`).

Formats ascii, binary_little_endian and binary_big_endian; the header is parsed strictly.
Vertex properties are found by name (any order, other properties ignored); colours are
``red/green/blue`` or ``diffuse_red/diffuse_green/diffuse_blue``. Elements before ``vertex`` are
skipped (in a binary file only when they have no list properties); elements after it are not read.
The declared vertex count is checked against the file's size (binary) or rows (ascii) before any
vertex array is allocated.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
COLOUR_NAMES = (("red", "green", "blue"), ("diffuse_red", "diffuse_green", "diffuse_blue"))
_MAX_HEADER = 1 << 20


def read_ply_vertices(path) -> tuple[np.ndarray, np.ndarray | None]:
    """Vertices of a PLY file -> (xyz float32 [N,3], rgb uint8 [N,3] or None when absent).

    16-bit and float colours are scaled to 0..255. Raises ValueError naming the file for a bad
    header, missing x/y/z, truncated data, or NaN/inf coordinates.
    """
    path = Path(path)
    columns = read_ply_vertex_columns(path)
    xyz = ply_xyz(columns)
    if not np.isfinite(xyz).all():
        raise ValueError(f"{path}: PLY vertices contain NaN/inf coordinates")
    names = _colour_names(columns)
    if names is None:
        return xyz, None
    if all(columns[c].dtype == np.uint8 for c in names):
        return xyz, np.stack([columns[c] for c in names], axis=1)
    return xyz, np.round(ply_colours(columns, path) * 255).astype(np.uint8)


def read_ply(path) -> tuple[np.ndarray, np.ndarray | None]:
    """A PLY cloud -> (xyz float32 [N,3], colours float32 [N,3] in [0,1] or None)."""
    path = Path(path)
    columns = read_ply_vertex_columns(path)
    return ply_xyz(columns), ply_colours(columns, path)


def ply_xyz(columns: dict[str, np.ndarray]) -> np.ndarray:
    """x, y, z columns of `read_ply_vertex_columns` -> float32 [N,3]."""
    return np.stack([columns[a] for a in "xyz"], axis=1).astype(np.float32)


def ply_colours(columns: dict[str, np.ndarray], path) -> np.ndarray | None:
    """Colour columns -> float32 [N,3] in [0,1] (uchar / 255, ushort / 65535, float clipped), or None."""
    names = _colour_names(columns)
    if names is None:
        return None
    rgb = np.stack([columns[c] for c in names], axis=1)
    if rgb.dtype == np.uint8:
        return (rgb / 255.0).astype(np.float32)
    if rgb.dtype == np.uint16:
        return (rgb / 65535.0).astype(np.float32)
    if rgb.dtype.kind == "f":
        return np.clip(rgb, 0.0, 1.0).astype(np.float32)
    types = sorted({columns[c].dtype.name for c in names})
    raise ValueError(f"{path}: PLY colours of type {'/'.join(types)} are not supported (uchar, ushort or float)")


def _colour_names(columns: dict[str, np.ndarray]) -> tuple[str, str, str] | None:
    return next((names for names in COLOUR_NAMES if all(c in columns for c in names)), None)


def read_ply_vertex_columns(path) -> dict[str, np.ndarray]:
    """The vertex element of a PLY file: {property name: [N] array of its declared type}.

    Raises ValueError naming the file for a bad header, a vertex element without x/y/z or with
    list properties, an unskippable element before it, or fewer vertices than the header says.
    """
    path = Path(path)
    header, body_start = _read_header(path)
    fmt, elements = _parse_header(header, path)
    names = [name for name, _, _ in elements]
    if "vertex" not in names:
        raise ValueError(f"{path}: PLY header has no 'vertex' element")
    at = names.index("vertex")
    count, props = elements[at][1], elements[at][2]
    if any(t is None for _, t in props):
        raise ValueError(f"{path}: list properties in the PLY vertex element are not supported")
    prop_names = [p for p, _ in props]
    for axis in "xyz":
        if axis not in prop_names:
            raise ValueError(f"{path}: PLY vertex element has no '{axis}' property")
    if _FORMATS[fmt] is None:
        return _read_ascii(path, body_start, elements, at)
    return _read_binary(path, body_start, elements, at, _FORMATS[fmt])


def _read_header(path: Path) -> tuple[list[str], int]:
    """(header lines without the final 'end_header', byte offset of the body)."""
    try:
        with open(path, "rb") as f:
            head = f.read(_MAX_HEADER)
    except OSError as err:
        raise ValueError(f"{path}: cannot read PLY file ({err.strerror or err})") from None
    if not head.startswith(b"ply") or head[3:4] not in (b"\n", b"\r"):
        raise ValueError(f"{path}: not a PLY file (no 'ply' magic line)")
    lines, start = [], 0
    while True:
        stop = head.find(b"\n", start)
        if stop < 0:
            raise ValueError(f"{path}: not a PLY file (no 'end_header' line in its first {_MAX_HEADER} bytes)")
        line = head[start:stop].rstrip(b"\r").decode("ascii", errors="replace")
        start = stop + 1
        if line.strip() == "end_header":
            return lines, start
        lines.append(line)


def _parse_header(lines: list[str], path: Path) -> tuple[str, list]:
    """(format, [(element name, count, [(property name, numpy type, or None for a list)])])."""
    fmt, elements = None, []
    for line in lines[1:]:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) == 3 and fmt is None and not elements:
            if words[1] not in _FORMATS:
                raise ValueError(f"{path}: unsupported PLY format {words[1]!r} (expected one of {', '.join(_FORMATS)})")
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3:
            if words[1] in (e[0] for e in elements):
                raise ValueError(f"{path}: PLY header declares element {words[1]!r} twice")
            elements.append((words[1], _ply_int(words[2], path), []))
        elif words[0] == "property" and elements:
            props = elements[-1][2]
            if len(words) == 5 and words[1] == "list" and words[2] in _PLY_TYPES and words[3] in _PLY_TYPES:
                name, numpy_type = words[4], None
            elif len(words) == 3 and words[1] in _PLY_TYPES:
                name, numpy_type = words[2], _PLY_TYPES[words[1]]
            else:
                raise ValueError(f"{path}: unsupported PLY property line {line!r}")
            if name in (p for p, _ in props):
                raise ValueError(f"{path}: PLY element {elements[-1][0]!r} declares property {name!r} twice")
            props.append((name, numpy_type))
        else:
            raise ValueError(f"{path}: malformed PLY header line {line!r}")
    if fmt is None:
        raise ValueError(f"{path}: PLY header has no 'format' line")
    return fmt, elements


def _read_binary(path: Path, body_start: int, elements: list, at: int, order: str) -> dict[str, np.ndarray]:
    offset = body_start
    for name, count, props in elements[:at]:
        if any(t is None for _, t in props):
            raise ValueError(f"{path}: binary PLY element {name!r} before 'vertex' has list properties, "
                             "which cannot be skipped without reading them (not supported)")
        offset += count * _row_dtype(props, order).itemsize
    _, count, props = elements[at]
    dtype = _row_dtype(props, order)
    available = path.stat().st_size - offset
    if count * dtype.itemsize > available:
        raise ValueError(
            f"{path}: truncated PLY: header says {count} vertices of {dtype.itemsize} bytes "
            f"({count * dtype.itemsize} bytes), the file has {max(available, 0)} bytes for them"
        )
    table = np.fromfile(path, dtype=dtype, count=count, offset=offset)
    return {name: table[name].astype(np.dtype(t)) for name, t in props}


def _row_dtype(props: list, order: str) -> np.dtype:
    return np.dtype([(name, order + t) for name, t in props])


def _read_ascii(path: Path, body_start: int, elements: list, at: int) -> dict[str, np.ndarray]:
    with open(path, "rb") as f:
        f.seek(body_start)
        rows = [row for row in f.read().decode("ascii", errors="replace").splitlines() if row.strip()]
    skip = sum(count for _, count, _ in elements[:at])
    _, count, props = elements[at]
    found = max(0, min(len(rows) - skip, count))
    if found < count:
        before = f" after {skip} rows of earlier elements" if skip else ""
        raise ValueError(f"{path}: truncated PLY: header says {count} vertices, the body has {found} rows{before}")
    if count == 0:
        return {name: np.zeros(0, t) for name, t in props}
    try:
        table = np.loadtxt(rows[skip: skip + count], dtype=np.float64, ndmin=2)
    except ValueError as err:
        raise ValueError(f"{path}: bad ascii PLY vertex data ({str(err).split(';')[0]})") from None
    if table.shape != (count, len(props)):
        raise ValueError(f"{path}: ascii PLY vertex rows have {table.shape[1]} values, "
                         f"the header declares {len(props)} properties")
    return {name: table[:, i].astype(t) for i, (name, t) in enumerate(props)}


def _ply_int(word: str, path: Path) -> int:
    try:
        value = int(word)
    except ValueError:
        raise ValueError(f"{path}: bad element count {word!r} in PLY header") from None
    if value < 0:
        raise ValueError(f"{path}: negative element count {value} in PLY header")
    return value
