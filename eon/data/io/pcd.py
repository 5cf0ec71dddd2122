"""PCD (Point Cloud Library) files read by their header, in numpy.

FIELDS/SIZE/TYPE/COUNT give each point's record (a numpy structured dtype), WIDTH x HEIGHT =
POINTS its count; x, y, z (float32 or float64) and an optional packed ``rgb``/``rgba`` colour
are found by name. ``DATA ascii`` and ``DATA binary`` are parsed here, their size checked
against the file before anything is allocated; ``DATA binary_compressed`` (LZF) is
decompressed by open3d's tensor reader once its size fields agree with the header and the file,
and its point count is checked against POINTS.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

_TYPES = {("F", 4): "f4", ("F", 8): "f8", **{(k, s): f"{k.lower()}{s}" for k in "IU" for s in (1, 2, 4, 8)}}
_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")
_DATA = ("ascii", "binary", "binary_compressed")
_MAX_HEADER = 1 << 20
_LZF_MAX_RATIO = 100  # LZF expands at most ~90x: a back-reference of 264 bytes costs 3


def read_pcd(path) -> tuple[np.ndarray, np.ndarray | None]:
    """A PCD cloud -> (xyz float32 [N,3], colours float32 [N,3] in [0,1] or None).

    Raises ValueError naming the file for a malformed header, no x/y/z field, or a body that
    does not hold the POINTS the header says.
    """
    path = Path(path)
    header, body_start = _read_header(path)
    dtype, points, data = _parse_header(header, path)
    if data == "binary_compressed":
        return _read_compressed(path, body_start, dtype, points)
    read = _read_binary if data == "binary" else _read_ascii
    table = read(path, body_start, dtype, points)
    xyz = np.stack([table[a] for a in "xyz"], axis=1).astype(np.float32)
    colour = next((c for c in ("rgb", "rgba") if c in dtype.names), None)
    if colour is None:
        return xyz, None
    packed = np.ascontiguousarray(table[colour]).view(np.uint32)
    rgb = np.stack([(packed >> shift) & 0xFF for shift in (16, 8, 0)], axis=1)
    return xyz, (rgb / 255.0).astype(np.float32)


def _read_header(path: Path) -> tuple[dict[str, list[str]], int]:
    """({keyword: its values}, byte offset of the body after the DATA line)."""
    try:
        with open(path, "rb") as f:
            head = f.read(_MAX_HEADER)
    except OSError as err:
        raise ValueError(f"{path}: cannot read PCD file ({err.strerror or err})") from None
    header, start = {}, 0
    while True:
        stop = head.find(b"\n", start)
        if stop < 0:
            what = "no DATA line" if header else "no PCD header"
            raise ValueError(f"{path}: not a PCD file ({what} in its first {min(len(head), _MAX_HEADER)} bytes)")
        words = head[start:stop].decode("ascii", errors="replace").split()
        start = stop + 1
        if not words or words[0].startswith("#"):
            continue
        key = words[0].upper()
        if key not in _KEYS:
            raise ValueError(f"{path}: not a PCD file (unknown header line {' '.join(words)[:60]!r})")
        if key in header:
            raise ValueError(f"{path}: PCD header has two {key} lines")
        header[key] = words[1:]
        if key == "DATA":
            return header, start


def _parse_header(header: dict[str, list[str]], path: Path) -> tuple[np.dtype, int, str]:
    """(the dtype of one point's record, POINTS, DATA)."""
    for key in ("FIELDS", "SIZE", "TYPE", "WIDTH"):
        if key not in header:
            raise ValueError(f"{path}: PCD header has no {key} line")
    fields = header["FIELDS"]
    counts = header.get("COUNT", ["1"] * len(fields))
    for key, values in (("SIZE", header["SIZE"]), ("TYPE", header["TYPE"]), ("COUNT", counts)):
        if len(values) != len(fields):
            raise ValueError(f"{path}: PCD SIZE/TYPE/COUNT must give one value per field: "
                             f"{key} has {len(values)} values for {len(fields)} fields")
    entries, pads = [], 0
    for name, size, kind, count in zip(fields, header["SIZE"], header["TYPE"], counts):
        type_ = _TYPES.get((kind.upper(), _pcd_int(size, "SIZE", path)))
        if type_ is None:
            raise ValueError(f"{path}: unsupported PCD field type {kind!r} of size {size} (field {name!r})")
        count = _pcd_int(count, "COUNT", path)
        if name == "_":
            name, pads = f"_pad{pads}", pads + 1
        elif name in (e[0] for e in entries):
            raise ValueError(f"{path}: PCD header declares field {name!r} twice")
        entries.append((name, "<" + type_, (count,)) if count != 1 else (name, "<" + type_))
    dtype = np.dtype(entries)
    for axis in "xyz":
        if axis not in dtype.names or dtype[axis].kind != "f" or dtype[axis].shape:
            raise ValueError(f"{path}: PCD header has no '{axis}' field of one float")
    for colour in ("rgb", "rgba"):
        if colour in dtype.names and (dtype[colour].itemsize != 4 or dtype[colour].shape):
            raise ValueError(f"{path}: PCD field {colour!r} must be one 4-byte packed colour")
    width = _pcd_int(_one(header, "WIDTH", path), "WIDTH", path)
    height = _pcd_int(_one(header, "HEIGHT", path), "HEIGHT", path) if "HEIGHT" in header else 1
    points = _pcd_int(_one(header, "POINTS", path), "POINTS", path) if "POINTS" in header else width * height
    if points != width * height:
        raise ValueError(f"{path}: PCD header's POINTS {points} is not WIDTH x HEIGHT = {width * height}")
    data = _one(header, "DATA", path).lower()
    if data not in _DATA:
        raise ValueError(f"{path}: unsupported PCD DATA {data!r} (expected one of {', '.join(_DATA)})")
    return dtype, points, data


def _read_binary(path: Path, body_start: int, dtype: np.dtype, points: int) -> np.ndarray:
    available = path.stat().st_size - body_start
    needed = points * dtype.itemsize
    if available < needed:
        raise ValueError(f"{path}: truncated PCD: header says {points} points of {dtype.itemsize} bytes "
                         f"({needed} bytes), the body has {available}")
    if available - needed >= dtype.itemsize:
        raise ValueError(f"{path}: PCD body holds {available} bytes, more than the {points} points of "
                         f"{dtype.itemsize} bytes ({needed} bytes) its header says")
    return np.fromfile(path, dtype=dtype, count=points, offset=body_start)


def _read_ascii(path: Path, body_start: int, dtype: np.dtype, points: int) -> np.ndarray:
    with open(path, "rb") as f:
        f.seek(body_start)
        rows = [row for row in f.read().decode("ascii", errors="replace").splitlines() if row.strip()]
    if len(rows) != points:
        problem = "truncated PCD" if len(rows) < points else "PCD body longer than its header"
        raise ValueError(f"{path}: {problem}: header says {points} points, the body has {len(rows)} rows")
    widths = [int(np.prod(dtype[name].shape)) for name in dtype.names]
    table = np.zeros(points, dtype=dtype)
    if points == 0:
        return table
    try:
        values = np.loadtxt(rows, dtype=np.float64, ndmin=2)
    except ValueError as err:
        raise ValueError(f"{path}: bad ascii PCD data ({str(err).split(';')[0]})") from None
    if values.shape[1] != sum(widths):
        raise ValueError(f"{path}: ascii PCD rows have {values.shape[1]} values, the header declares {sum(widths)}")
    column = 0
    for name, width in zip(dtype.names, widths):
        part = values[:, column: column + width].reshape((points, *dtype[name].shape))
        column += width
        if name in ("rgb", "rgba") and dtype[name].kind == "f":
            table[name] = _ascii_packed_colour(part)
        else:
            table[name] = part
    return table


def _ascii_packed_colour(values: np.ndarray) -> np.ndarray:
    """A float ``rgb`` column of an ascii PCD [N] -> its packed bits as float32 [N]: PCL writes the
    value as the uint32 integer (opaque colours are NaN as floats), older writers as the float."""
    integral = (values >= 1) & (values <= 0xFFFFFFFF) & (values == np.round(values))
    as_int = np.where(integral, values, 0).astype(np.uint32).view(np.float32)
    return np.where(integral, as_int, values.astype(np.float32))


def _read_compressed(path: Path, body_start: int, dtype: np.dtype, points: int) -> tuple[np.ndarray, np.ndarray | None]:
    with open(path, "rb") as f:
        f.seek(body_start)
        sizes = f.read(8)
    available = path.stat().st_size - body_start - 8
    if len(sizes) < 8:
        raise ValueError(f"{path}: truncated PCD: binary_compressed data has no size fields")
    compressed, uncompressed = np.frombuffer(sizes, "<u4").tolist()
    needed = points * dtype.itemsize
    if compressed > available:
        raise ValueError(f"{path}: truncated PCD: its compressed block is {compressed} bytes, the file has {available}")
    if uncompressed != needed or needed > _LZF_MAX_RATIO * compressed + 64:
        raise ValueError(f"{path}: PCD header says {points} points of {dtype.itemsize} bytes ({needed} bytes), "
                         f"its compressed block holds {uncompressed} bytes in {compressed}")
    from eon.data.io.pointcloud import _import_open3d

    o3d = _import_open3d()
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        cloud = o3d.t.io.read_point_cloud(str(path))
    found = len(cloud.point.positions) if "positions" in cloud.point else 0
    if found != points:
        raise ValueError(f"{path}: damaged PCD: header says {points} points, its compressed data gave {found}")
    xyz = cloud.point.positions.numpy().astype(np.float32)
    if not ({"rgb", "rgba"} & set(dtype.names)):
        return xyz, None
    if "colors" not in cloud.point:
        raise ValueError(f"{path}: damaged PCD: its colour field could not be decompressed")
    rgb = cloud.point.colors.numpy()
    return xyz, (rgb / 255.0).astype(np.float32) if rgb.dtype == np.uint8 else np.clip(rgb, 0, 1).astype(np.float32)


def _one(header: dict[str, list[str]], key: str, path: Path) -> str:
    if len(header[key]) != 1:
        raise ValueError(f"{path}: PCD {key} line must hold one value, got {' '.join(header[key])!r}")
    return header[key][0]


def _pcd_int(word: str, key: str, path: Path) -> int:
    try:
        value = int(word)
    except ValueError:
        raise ValueError(f"{path}: bad {key} value {word!r} in PCD header") from None
    if value < 0:
        raise ValueError(f"{path}: negative {key} value {value} in PCD header")
    return value
