"""Point-cloud files in, box wireframes out.

`read_point_cloud` reads the formats a user is likely to hold a single scan in:

| extension | layout | features |
|---|---|---|
| ``.ply`` | ascii or binary PLY, read in numpy (`eon.data.io.ply`), vertex properties by name | RGB in [0,1] when the vertices have colours |
| ``.pcd`` | PCD read by its header (`eon.data.io.pcd`): DATA ascii, binary, binary_compressed | RGB in [0,1] from ``rgb``/``rgba`` |
| ``.bin`` | raw little-endian float32, N x (3 + F), no header (KITTI velodyne style) | the F columns |
| ``.npy`` | a numpy array [N, >=3] | the columns after x, y, z |
| ``.npz`` | a numpy archive: its array ``points`` [N, >=3], or its only array | the columns after x, y, z |
| ``.las``, ``.laz`` | ASPRS LiDAR, read with laspy (``pip install 'eon[las]'``: laspy + lazrs) | RGB in [0,1] when the point format has colours |

PLY: ascii, binary_little_endian or binary_big_endian; colours red/green/blue or diffuse_*,
8-bit, 16-bit or float. PCD: any FIELDS/SIZE/TYPE/COUNT with float32 or float64 x, y, z; a
binary_compressed body is decompressed by open3d's tensor reader. open3d's legacy reader is not
used: it makes up points for a short body and scrambles reordered properties.

Every format is checked: a header that promises more points than the file holds (refused
before allocating them), an array that looks transposed ([3, N]), a complex or pickled array,
points that are all the same point, NaN/inf or too distant coordinates are refused with a
ValueError naming the file. Points are in whatever frame the file uses; the detector expects the
scene frame (z up, metres).
`write_box_wireframes_ply` writes boxes as a PLY line set (8 corners, 12 edges per box) that
MeshLab, CloudCompare or open3d open next to the cloud.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from eon.data.io.pcd import read_pcd
from eon.data.io.ply import read_ply
from eon.geometry.boxes import box_corners, validate_boxes

EXTENSIONS = (".ply", ".pcd", ".bin", ".npy", ".npz", ".las", ".laz")

# The 12 edges of a box as pairs of corner indices (corner order of eon.geometry.boxes:
# 0-3 bottom face counter-clockwise, 4-7 the top face above them).
BOX_EDGES = ((0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7))


NUMPY_MAGIC = {".npy": b"\x93NUMPY", ".npz": b"PK\x03\x04"}  # .npz files are zip archives


def load_numpy(path, kind: str = ".npy"):
    """``np.load(path, allow_pickle=False)`` of a ``kind`` (".npy" array or ".npz" archive) file;
    ValueError naming the file when it is not one (a text file renamed, say) or is truncated, so
    numpy's advice to unpickle untrusted bytes never reaches the user."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(64)
    except OSError as err:
        raise ValueError(f"{path}: cannot read ({err.strerror or err})") from None
    if not head.startswith(NUMPY_MAGIC[kind]):
        printable = head and all(32 <= b < 127 or b in b"\t\r\n" for b in head)
        holds = "nothing (empty file)" if not head else f"text ({head[:24]!r}...)" if printable else "other binary data"
        raise ValueError(f"{path}: not a numpy {kind} file (no {kind} header; it holds {holds})")
    try:
        return np.load(path, allow_pickle=False)
    except Exception as err:  # noqa: BLE001 - ValueError, EOFError, zipfile.BadZipFile, ...: a damaged file
        if _is_pickle_error(err):
            raise ValueError(f"{path}: holds pickled Python objects (dtype object), which are not read; "
                             "save a numeric array") from None
        raise ValueError(f"{path}: damaged or truncated {kind} file ({type(err).__name__}: {err})") from None


def _is_pickle_error(err: Exception) -> bool:
    return isinstance(err, ValueError) and "allow_pickle=False" in str(err)


# float32 squared distances overflow near 1e19 and lose centimetres beyond ~1e5 m
MAX_COORDINATE = 1e5
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}  # metres per unit


def read_point_cloud(path, num_features: int = 0, units: str = "m") -> tuple[np.ndarray, np.ndarray | None]:
    """Read a point cloud file: (points float32 [N,3], features float32 [N,F] or None).

    ``num_features`` is the F of a ``.bin`` file (its rows are 3 + F float32 values); the other
    formats say their own width. ``units`` (a key of ``UNITS``: "m", "cm", "mm") says what the
    file's coordinates are: the distance limit applies in metres. Raises ValueError naming
    the file when it is missing, has an unknown extension, a bad size or shape, no points, or
    NaN/inf or too distant coordinates.
    """
    if units not in UNITS:
        raise ValueError(f"{path}: units must be one of {', '.join(UNITS)}, got {units!r}")
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in EXTENSIONS:
        expected = ", ".join(EXTENSIONS)
        raise ValueError(f"{path}: unknown point cloud extension {path.suffix!r} (expected one of {expected})")
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    if suffix == ".ply":
        points, features = read_ply(path)
    elif suffix == ".pcd":
        points, features = read_pcd(path)
    elif suffix == ".bin":
        points, features = _read_bin(path, num_features)
    elif suffix in (".las", ".laz"):
        points, features = _read_las(path)
    else:
        points, features = _read_npy(path)
    if points.shape[0] == 0:
        raise ValueError(f"{path}: empty point cloud (0 points)")
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():
        raise ValueError(f"{path}: {int((~finite).sum())} of {len(points)} points have NaN/inf coordinates")
    if features is not None and not np.isfinite(features).all():
        raise ValueError(f"{path}: point features contain NaN/inf")
    if len(points) > 1 and (points == points[0]).all():
        x, y, z = points[0].tolist()
        raise ValueError(f"{path}: all {len(points)} points are the same point ({x:.6g}, {y:.6g}, {z:.6g})")
    largest = float(np.abs(points).max())
    metres_per_unit = UNITS[units]
    if largest * metres_per_unit > MAX_COORDINATE:
        read_as = "m" if units == "m" else f"{units} ({largest * metres_per_unit:.3g} m)"
        raise ValueError(f"{path}: coordinates reach {largest:.3g} {read_as}; expected a cloud within "
                         f"{MAX_COORDINATE:.0e} m of the origin (other units, or georeferenced: recentre the cloud)")
    return points, features


def _read_bin(path: Path, num_features: int) -> tuple[np.ndarray, np.ndarray | None]:
    if num_features < 0:
        raise ValueError(f"{path}: the number of features per point must be >= 0, got {num_features}")
    width = 3 + num_features
    size = path.stat().st_size
    if size % (4 * width):
        raise ValueError(
            f"{path}: {size} bytes is not a whole number of points of {width} float32 values "
            f"(3 coordinates + {num_features} features = {4 * width} bytes each)"
        )
    data = np.fromfile(path, dtype="<f4").reshape(-1, width)
    return np.ascontiguousarray(data[:, :3]), (np.ascontiguousarray(data[:, 3:]) if num_features else None)


MAX_NUMPY_COLUMNS = 16  # a wider array with more columns than rows is taken for a transposed cloud


def _read_npy(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """A ``.npy`` array, or the ``points`` (else only) array of a ``.npz`` archive: [N, 3 + F]."""
    if path.suffix.lower() == ".npz":
        with load_numpy(path, ".npz") as archive:
            names = archive.files
            if "points" not in names and len(names) != 1:
                raise ValueError(f"{path}: a .npz cloud needs an array named 'points' or a single array, "
                                 f"got {', '.join(names) or 'none'}")
            name = "points" if "points" in names else names[0]
            try:
                data = archive[name]
            except ValueError as err:  # an object (pickled) array, a damaged member
                if _is_pickle_error(err):
                    raise ValueError(f"{path}: its array {name!r} holds pickled Python objects (dtype object), "
                                     "which are not read; save a numeric array") from None
                raise ValueError(f"{path}: cannot read its array ({err})") from None
    else:
        data = load_numpy(path, ".npy")
    if np.iscomplexobj(data):
        raise ValueError(f"{path}: holds complex numbers ({data.dtype}); a cloud needs real coordinates")
    if data.ndim != 2 or data.shape[1] < 3 or not np.issubdtype(data.dtype, np.number):
        raise ValueError(f"{path}: expected a numeric array of shape [N, >=3], got {data.dtype} {list(data.shape)}")
    if data.shape[1] > max(data.shape[0], MAX_NUMPY_COLUMNS):
        raise ValueError(f"{path}: looks transposed ({list(data.shape)}): points must be rows; save arr.T")
    data = data.astype(np.float32)
    features = np.ascontiguousarray(data[:, 3:]) if data.shape[1] > 3 else None
    return np.ascontiguousarray(data[:, :3]), features


def _read_las(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    try:
        import laspy
    except ImportError:
        raise ValueError(f"{path}: reading .las/.laz needs laspy (pip install 'eon[las]', or laspy lazrs)") from None
    try:
        las = laspy.read(path)
    except Exception as err:  # noqa: BLE001 - LaspyException, missing LAZ backend, truncated file, ...
        raise ValueError(f"{path}: cannot read as {path.suffix} ({type(err).__name__}: {err})") from None
    points = np.stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)], 1).astype(np.float32)
    features = None
    if {"red", "green", "blue"} <= set(las.point_format.dimension_names):
        rgb = np.stack([np.asarray(las.red), np.asarray(las.green), np.asarray(las.blue)], 1).astype(np.float32)
        # LAS colours are 16-bit; some writers store 8-bit values in them
        features = rgb / (255.0 if rgb.size and rgb.max() <= 255 else 65535.0)
    return points, features


def _import_open3d():
    """open3d, imported on first use (its wheel links libusb, which must be loaded first)."""
    import ctypes

    try:
        import libusb_package

        library = libusb_package.get_library_path()
        if library is not None:
            ctypes.CDLL(str(library), mode=ctypes.RTLD_GLOBAL)
    except ImportError:
        pass  # a system libusb may do
    import open3d

    return open3d


def write_box_wireframes_ply(path, boxes, labels, class_names: Sequence[str], corners_to=None) -> Path:
    """Write boxes [K,7] (scene frame) as an ASCII PLY line set; returns the path.

    ``corners_to``: a function [M,3] -> [M,3] taking the corners into the frame to write (the
    cloud file's own frame, say); default: the scene frame.

    Vertices are the 8 corners of each box (box k owns vertices 8k..8k+7), coloured by the class
    ``labels[k]`` (colours of `dashboards.scene.class_colors`, so they match the rerun view);
    ``element edge`` holds the 12 edges of each box as (vertex1, vertex2), coloured the same (the
    colours open3d's ``read_line_set`` shows).
    """
    path = Path(path)
    boxes = torch.as_tensor(boxes, dtype=torch.float32).reshape(-1, 7)
    validate_boxes(boxes, str(path))
    labels = np.asarray(labels, dtype=np.int64).reshape(-1)
    if len(labels) != len(boxes):
        raise ValueError(f"{path}: {len(boxes)} boxes but {len(labels)} labels")
    if len(labels) and (labels.min() < 0 or labels.max() >= len(class_names)):
        raise ValueError(f"{path}: labels must be in [0, {len(class_names) - 1}], got {sorted(set(labels.tolist()))}")
    corners = box_corners(boxes).reshape(-1, 3).numpy()
    if corners_to is not None:
        corners = np.asarray(corners_to(corners), dtype=np.float64).reshape(-1, 3)
    colors = np.repeat(_class_colors(len(class_names))[labels], 8, axis=0)
    edges = (np.arange(len(boxes))[:, None, None] * 8 + np.array(BOX_EDGES)[None]).reshape(-1, 2)
    header = [
        "ply",
        "format ascii 1.0",
        f"comment EON box wireframes, {'scene frame (z up)' if corners_to is None else 'frame of the cloud file'}; "
        "classes: " + " ".join(class_names),
        f"element vertex {len(corners)}",
        "property float x",
        "property float y",
        "property float z",
        "property uchar red",
        "property uchar green",
        "property uchar blue",
        f"element edge {len(edges)}",
        "property int vertex1",
        "property int vertex2",
        "property uchar red",
        "property uchar green",
        "property uchar blue",
        "end_header",
    ]
    lines = header + [f"{x:.6f} {y:.6f} {z:.6f} {r} {g} {b}" for (x, y, z), (r, g, b) in zip(corners, colors.tolist())]
    edge_colors = np.repeat(colors[::8], len(BOX_EDGES), axis=0)
    lines += [" ".join(map(str, (*edge, *color))) for edge, color in zip(edges.tolist(), edge_colors.tolist())]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


def _class_colors(num_classes: int) -> np.ndarray:
    from dashboards.scene import class_colors  # imports rerun, so not at module level

    return class_colors(num_classes)
