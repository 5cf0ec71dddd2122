"""Scan2CAD annotations on ScanNetV2 scans -> oriented z-up boxes, and the prepared dataset.

A Scan2CAD entry gives the scan pose ``trs`` and aligned CAD models, each with ``trs``
(quaternion w,x,y,z; translation; scale), ``bbox`` half-extents and ``center`` in CAD
coordinates. The box in scan coordinates is ``A = inv(M(scan)) M(model) T(center) diag(bbox)``
with ``M = T R S``: A maps the cube [-1,1]^3 onto the box, so A's columns are the box's
half-axes (CAD x, y, z) and its translation is the box centre.

CAD frame (ShapeNet): y is up and the object faces -z. Checked on the sample scene0470_00:
the upper part of all five chairs (their seat backs) sits at +z in CAD coordinates, so the
front is -z. Our box (DESIGN.md): the CAD axis nearest scan +z is the height (dz); the front
axis gives dx and the yaw (its direction projected on the ground plane, CCW from x); the last
axis gives dy. The box is made upright (gravity aligned) keeping the annotated centre and
extents; Scan2CAD's up axes are within a few degrees of +z.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from eon.data.classes import (
    SCAN2CAD_CLASSES,
    SYMMETRY_FOUR_FOLD,
    SYMMETRY_INFINITE,
    SYMMETRY_NONE,
    SYMMETRY_TWO_FOLD,
)
from eon.data.io.pointcloud import load_numpy
from eon.data.schema import make_scene

SYMMETRY_CODES = {
    "__SYM_NONE": SYMMETRY_NONE,
    "__SYM_ROTATE_UP_2": SYMMETRY_TWO_FOLD,
    "__SYM_ROTATE_UP_4": SYMMETRY_FOUR_FOLD,
    "__SYM_ROTATE_UP_INF": SYMMETRY_INFINITE,
}

# ShapeNet top-level category name (shapenet_taxonomy.json) -> detection class; every other
# category is "others" (the paper keeps 9 classes with > 200 instances, the rest go to others).
CATEGORY_TO_CLASS = {
    "chair": "chair",
    "table": "table",
    "cabinet": "cabinet",
    "file,file cabinet,filing cabinet": "cabinet",
    "ashcan,trash can,garbage can,wastebin,ash bin,ash-bin,ashbin,dustbin,trash barrel,trash bin": "trash_bin",
    "bookshelf": "bookshelf",
    "display,video display": "display",
    "sofa,couch,lounge": "sofa",
    "bench": "sofa",
    "bathtub,bathing tub,bath,tub": "bathtub",
    "bed": "bed",
}


class ShapeNetClassMap:
    """ShapeNet synset id -> Scan2CAD detection class index, via the ShapeNet taxonomy file.

    A synset is mapped to its top-level category (following ``children`` links), then through
    `CATEGORY_TO_CLASS`; top-level categories not listed there are "others". A synset absent
    from the taxonomy raises ValueError naming the synset and the annotation source.
    """

    def __init__(self, taxonomy_file):
        path = Path(taxonomy_file)
        try:
            entries = json.loads(path.read_text())
            parent = {child: e["synsetId"] for e in entries for child in e.get("children", [])}
            names = {e["synsetId"]: e["name"] for e in entries}
        except OSError as err:
            raise ValueError(f"{path}: cannot read ShapeNet taxonomy ({err.strerror or err})") from None
        except (json.JSONDecodeError, KeyError, TypeError, AttributeError) as err:
            raise ValueError(f"{path}: malformed ShapeNet taxonomy ({type(err).__name__}: {err})") from None
        self.taxonomy_file = path
        self._class = {}
        for synset in names:
            top = synset
            while top in parent:
                top = parent[top]
            name = CATEGORY_TO_CLASS.get(names[top], "others")
            self._class[synset] = SCAN2CAD_CLASSES.index(name)

    def __call__(self, synset: str, source: str = "<annotation>") -> int:
        try:
            return self._class[synset]
        except KeyError:
            raise ValueError(
                f"{source}: unknown ShapeNet synset {synset!r} (not in {self.taxonomy_file})"
            ) from None


def load_scan2cad_annotations(path) -> dict[str, dict]:
    """``full_annotations.json`` (a list of scene entries, or one entry) -> {id_scan: entry}."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except OSError as err:
        raise ValueError(f"{path}: cannot read Scan2CAD annotations ({err.strerror or err})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: malformed JSON ({err})") from None
    entries = [data] if isinstance(data, dict) else data
    if not isinstance(entries, list) or not all(isinstance(e, dict) and "id_scan" in e for e in entries):
        raise ValueError(f"{path}: expected a list of Scan2CAD scene entries with 'id_scan'")
    return {e["id_scan"]: e for e in entries}


def quaternion_matrix(q) -> np.ndarray:
    """[3,3] rotation of a quaternion (w, x, y, z) (normalised first)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def trs_matrix(trs: dict, source: str = "<annotation>") -> np.ndarray:
    """[4,4] ``M = T R S`` of a Scan2CAD ``trs`` dict (translation, rotation w,x,y,z, scale)."""
    try:
        t = np.asarray(trs["translation"], dtype=np.float64).reshape(3)
        q = np.asarray(trs["rotation"], dtype=np.float64).reshape(4)
        s = np.asarray(trs["scale"], dtype=np.float64).reshape(3)
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{source}: malformed trs ({type(err).__name__}: {err})") from None
    if not (np.isfinite(t).all() and np.isfinite(q).all() and np.isfinite(s).all()):
        raise ValueError(f"{source}: trs has NaN/inf values")
    if np.linalg.norm(q) < 1e-8 or (s <= 0).any():
        raise ValueError(f"{source}: degenerate trs (zero quaternion or scale <= 0: {s.tolist()})")
    m = np.eye(4)
    m[:3, :3] = quaternion_matrix(q) * s  # R @ diag(s)
    m[:3, 3] = t
    return m


def cube_to_box_matrix(scan_trs: dict, model: dict, source: str = "<annotation>") -> np.ndarray:
    """[4,4] ``inv(M(scan)) M(model) T(center) diag(bbox)``: maps [-1,1]^3 onto the box in scan coords."""
    try:
        center = np.asarray(model["center"], dtype=np.float64).reshape(3)
        half = np.asarray(model["bbox"], dtype=np.float64).reshape(3)
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{source}: malformed model center/bbox ({type(err).__name__}: {err})") from None
    if not (np.isfinite(center).all() and np.isfinite(half).all()) or (half <= 0).any():
        raise ValueError(f"{source}: degenerate model bbox {half.tolist()} (need finite half-extents > 0)")
    offset = np.eye(4)
    offset[:3, 3] = center
    return np.linalg.inv(trs_matrix(scan_trs, source)) @ trs_matrix(model["trs"], source) @ offset @ np.diag([*half, 1.0])


def box_from_cube_matrix(matrix: np.ndarray) -> np.ndarray:
    """[4,4] cube->box map (columns = CAD x, y, z half-axes) -> z-up box (cx,cy,cz,dx,dy,dz,yaw)."""
    axes = matrix[:3, :3]
    half = np.linalg.norm(axes, axis=0)
    up = int(np.argmax(np.abs(axes[2]) / half))
    # front: CAD -z; for a model lying with its z axis up, fall back to CAD +y
    front = 1 if up == 2 else 2
    direction = -axes[:, 2] if front == 2 else axes[:, 1]
    side = 3 - up - front
    yaw = np.arctan2(direction[1], direction[0])
    return np.array([*matrix[:3, 3], 2 * half[front], 2 * half[side], 2 * half[up], yaw])


def scan2cad_boxes(entry: dict, class_map: ShapeNetClassMap, align: np.ndarray | None = None, source: str = "<annotation>"):
    """Boxes of one Scan2CAD scene entry -> (boxes float64 [K,7], labels int64 [K], symmetry int64 [K]).

    ``align`` (a 4x4 ScanNet axisAlignment) is applied to the boxes so they match aligned points.
    The ``sym`` field gives the symmetry code (absent: none).
    """
    source = f"{source} ({entry.get('id_scan', '?')})"
    models = entry.get("aligned_models")
    if "trs" not in entry or not isinstance(models, list):
        raise ValueError(f"{source}: Scan2CAD entry needs 'trs' and an 'aligned_models' list")
    boxes, labels, symmetry = [], [], []
    for i, model in enumerate(models):
        where = f"{source} model {i}"
        if not isinstance(model, dict) or "catid_cad" not in model or "trs" not in model:
            raise ValueError(f"{where}: aligned model needs 'catid_cad' and 'trs'")
        matrix = cube_to_box_matrix(entry["trs"], model, where)
        if align is not None:
            matrix = align @ matrix
        boxes.append(box_from_cube_matrix(matrix))
        labels.append(class_map(model["catid_cad"], where))
        sym = model.get("sym", "__SYM_NONE")
        if sym not in SYMMETRY_CODES:
            raise ValueError(f"{where}: unknown symmetry {sym!r}; expected one of {', '.join(SYMMETRY_CODES)}")
        symmetry.append(SYMMETRY_CODES[sym])
    return (
        np.array(boxes, dtype=np.float64).reshape(-1, 7),
        np.array(labels, dtype=np.int64),
        np.array(symmetry, dtype=np.int64),
    )


def scan2cad_mean_sizes(mean_size_file) -> torch.Tensor:
    """float32 [10,3] mean box sizes (dx front, dy side, dz up) in `SCAN2CAD_CLASSES` order.

    ``mean_size.npy`` (13 rows: the 9 classes, bag, printer, lamp, others) stores (width along
    CAD x, depth along the front axis, height): a display is (0.61, 0.17, 0.48). Our boxes put
    the front axis first, so its first two columns are swapped; rows 0-8 and 12 are kept.
    """
    path = Path(mean_size_file)
    table = load_numpy(path, ".npy")
    if table.shape != (13, 3) or not np.isfinite(table).all() or (table <= 0).any():
        raise ValueError(f"{path}: mean sizes must be 13 rows of 3 positive sizes, got shape {list(table.shape)}")
    rows = table[[0, 1, 2, 3, 4, 5, 6, 7, 8, 12]]
    return torch.from_numpy(rows[:, [1, 0, 2]].astype(np.float32))


# Keys of a prepared scene cache file (``<scene>.npz``, written by eon.data.readers.prepare).
CACHE_KEYS = ("points", "colors", "instance", "boxes", "labels", "symmetry")


def read_cache(path, keys: tuple[str, ...] = CACHE_KEYS) -> dict[str, np.ndarray]:
    """Arrays ``keys`` of one prepared ``<scene>.npz`` (no pickle); ValueError naming the file if broken."""
    path = Path(path)
    try:
        with load_numpy(path, ".npz") as data:
            arrays = {key: data[key] for key in keys}
    except KeyError as err:
        raise ValueError(f"{path}: prepared scene is missing array {err}") from None
    except (OSError, ValueError, EOFError) as err:
        raise ValueError(f"{path}: cannot read prepared scene ({err})") from None
    return arrays


def prepared_scenes(cache_dir: Path, split: str | None, pattern: str = "*.npz") -> list[str]:
    """Names of the prepared scenes (``<name>.npz`` matching ``pattern``) in ``cache_dir``: all of
    them (sorted) for ``split=None``, else those of the ``<split>.txt`` list, in its order."""
    prepared = sorted(p.stem for p in Path(cache_dir).glob(pattern) if not p.name.startswith("."))
    if split is None:
        return prepared
    list_file = Path(cache_dir) / f"{split}.txt"
    if not list_file.exists():
        raise ValueError(f"{list_file}: no split list {split!r} in the prepared folder")
    wanted = [s.strip() for s in list_file.read_text().splitlines() if s.strip()]
    available = set(prepared)
    return [s for s in wanted if s in available]


class ScanNetScan2CAD(Dataset):
    """Scenes prepared by `eon.data.readers.prepare.prepare_scannet` (ScanNetV2 meshes + Scan2CAD boxes).

    ``split``: "train", "val", "test" (the ``<split>.txt`` list written by prepare), or None for
    every prepared scene. Item: a scene (eon.data.schema), ``point_features`` = RGB in [0,1]
    [P,3], labels in `SCAN2CAD_CLASSES` order, Scan2CAD symmetry codes.
    """

    classes = SCAN2CAD_CLASSES

    def __init__(self, cache_dir, split: str | None = None):
        self.cache_dir = Path(cache_dir)
        if not self.cache_dir.is_dir():
            raise ValueError(f"{self.cache_dir}: prepared ScanNet/Scan2CAD folder does not exist")
        self.scenes = prepared_scenes(self.cache_dir, split, "scene*.npz")

    def __len__(self) -> int:
        return len(self.scenes)

    def __getitem__(self, index: int):
        path = self.cache_dir / f"{self.scenes[index]}.npz"
        data = read_cache(path)
        return make_scene(
            torch.from_numpy(data["points"].astype(np.float32)),
            torch.from_numpy(data["colors"].astype(np.float32) / 255.0),
            torch.from_numpy(data["instance"].astype(np.int64)),
            torch.from_numpy(data["boxes"].astype(np.float32)),
            torch.from_numpy(data["labels"].astype(np.int64)),
            torch.from_numpy(data["symmetry"].astype(np.int64)),
            scene_index=index,
            source=str(path),
        )
