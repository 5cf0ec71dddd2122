"""`eon prepare scannet`: ScanNetV2 meshes + Scan2CAD boxes -> one compact ``.npz`` per scene.

Each ``<scene>.npz`` holds points float32 [N,3] (mesh vertices, axis aligned when the scan's
``<scene>.txt`` has an ``axisAlignment``), colors uint8 [N,3], instance int16 [N], boxes float32
[K,7], labels int64 [K], symmetry int64 [K]. Files are written to a temporary name and renamed,
so a killed run leaves no half-written scene and a rerun skips the scenes already done. The
split lists (train/val/test.txt) are copied next to the scenes for `ScanNetScan2CAD`.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from eon.data.readers.scan2cad import ShapeNetClassMap, load_scan2cad_annotations, scan2cad_boxes
from eon.data.io.ply import read_ply_vertices
from eon.data.readers.scannet import instance_from_boxes, read_axis_alignment, transform_points

SPLITS = ("train", "val", "test")


@dataclass
class PrepareReport:
    """What `prepare_scannet` did: scene ids written, already present, failed (id -> reason), ..."""

    written: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    unannotated: list[str] = field(default_factory=list)  # scans with no Scan2CAD entry
    missing: list[str] = field(default_factory=list)  # annotated scenes absent from the scans folder

    def summary(self) -> str:
        lines = [
            f"{len(self.written)} written, {len(self.skipped)} already done, {len(self.failed)} failed, "
            f"{len(self.unannotated)} scans without Scan2CAD boxes, {len(self.missing)} annotated scenes not found"
        ]
        lines += [f"  failed {scene}: {reason}" for scene, reason in self.failed.items()]
        return "\n".join(lines)

    __str__ = summary


def default_splits_dir() -> Path:
    """Dataset metadata folder: ``$EON_SPLITS``, else ``<repo>/../shared/data/splits``."""
    if os.environ.get("EON_SPLITS"):
        return Path(os.environ["EON_SPLITS"])
    return Path(__file__).resolve().parents[4] / "shared" / "data" / "splits"


def find_scans(scans_dir: Path) -> dict[str, Path]:
    """{scene id: mesh path} for ``<scene>/<scene>_vh_clean_2.ply`` or ``<scene>_vh_clean_2.ply``."""
    meshes = list(scans_dir.glob("scene*/scene*_vh_clean_2.ply")) + list(scans_dir.glob("scene*_vh_clean_2.ply"))
    return {p.name[: -len("_vh_clean_2.ply")]: p for p in sorted(meshes)}


def prepare_scene(mesh: Path, entry: dict, class_map: ShapeNetClassMap, annotation_source: str) -> dict[str, np.ndarray]:
    """Arrays of one scene's cache file (see the module docstring)."""
    xyz, rgb = read_ply_vertices(mesh)
    if len(xyz) == 0:
        raise ValueError(f"{mesh}: mesh has no vertices")
    scene = mesh.name[: -len("_vh_clean_2.ply")]
    meta = mesh.parent / f"{scene}.txt"
    align = read_axis_alignment(meta) if meta.exists() else None
    if align is not None:
        xyz = transform_points(align, xyz)
    boxes, labels, symmetry = scan2cad_boxes(entry, class_map, align, annotation_source)
    boxes = boxes.astype(np.float32)
    if not np.isfinite(boxes).all() or (boxes[:, 3:6] <= 0).any():
        raise ValueError(f"{annotation_source} ({scene}): degenerate box (NaN/inf or size <= 0)")
    return {
        "points": xyz.astype(np.float32),
        "colors": rgb if rgb is not None else np.zeros((len(xyz), 3), np.uint8),
        "instance": instance_from_boxes(xyz, boxes).numpy().astype(np.int16),
        "boxes": boxes,
        "labels": labels,
        "symmetry": symmetry,
    }


def write_cache(path: Path, arrays: dict[str, np.ndarray]) -> Path:
    """``np.savez`` to a hidden temporary name beside ``path``, then renamed onto it: a killed run
    leaves the previous file (or none), never a half-written one."""
    temporary = path.parent / f".{path.stem}.tmp.npz"
    np.savez(temporary, **arrays)
    os.replace(temporary, path)
    return path


def progress_line(what: str, done: int, total: int, item: str = "", stream=None) -> None:
    """One self-overwriting progress line on stderr: ``what [####....] done/total item``; a
    newline once ``done == total``."""
    stream = stream or sys.stderr
    width = 24
    filled = width * done // max(total, 1)
    end = "\n" if done >= total else ""
    print(f"\r{what} [{'#' * filled}{'.' * (width - filled)}] {done}/{total} {item}", end=end, file=stream,
          flush=True)


def _readable_cache(path: Path) -> bool:
    """True when a prepared scene file opens and holds its arrays (a truncated one is redone)."""
    try:
        with np.load(path) as data:  # opening reads the zip directory at the end of the file
            return {"points", "boxes", "labels"} <= set(data.files)
    except Exception:  # noqa: BLE001 - any unreadable file (BadZipFile, EOFError, KeyError, ...) is redone
        return False


def prepare_scannet(scans_dir, scan2cad_file, out_dir, splits_dir=None, progress: bool = True) -> PrepareReport:
    """Write ``out_dir/<scene>.npz`` for every scan in ``scans_dir`` that Scan2CAD annotates.

    ``scans_dir``: ScanNet ``scans/`` (``<scene>/<scene>_vh_clean_2.ply`` + ``<scene>.txt``).
    ``scan2cad_file``: Scan2CAD ``full_annotations.json``. ``splits_dir``: metadata folder with
    ``shapenet_taxonomy.json`` and ``scan2cad/scannetv2_{train,val,test}.txt`` (default:
    `default_splits_dir`). A scene that cannot be read is reported in ``failed`` and the others
    go on; scenes already in ``out_dir`` are skipped. Progress goes to stderr.
    """
    scans_dir, out_dir = Path(scans_dir), Path(out_dir)
    splits_dir = Path(splits_dir) if splits_dir is not None else default_splits_dir()
    if not scans_dir.is_dir():
        raise ValueError(f"{scans_dir}: ScanNet scans folder does not exist")
    taxonomy = splits_dir / "shapenet_taxonomy.json"
    if not taxonomy.exists():
        raise ValueError(f"{taxonomy}: ShapeNet taxonomy not found (pass --splits DIR, splits_dir= from Python, or set EON_SPLITS)")
    class_map = ShapeNetClassMap(taxonomy)
    annotations = load_scan2cad_annotations(scan2cad_file)
    out_dir.mkdir(parents=True, exist_ok=True)

    scans = find_scans(scans_dir)
    if not scans:
        raise ValueError(f"{scans_dir}: no ScanNet scans found (expected scene*/scene*_vh_clean_2.ply)")
    report = PrepareReport(
        unannotated=[s for s in scans if s not in annotations],
        missing=sorted(s for s in annotations if s not in scans),
    )
    todo = [s for s in scans if s in annotations]
    for i, scene in enumerate(todo):
        if progress:
            progress_line("prepare scannet", i + 1, len(todo), scene)
        target = out_dir / f"{scene}.npz"
        if target.exists() and _readable_cache(target):
            report.skipped.append(scene)
            continue
        try:
            arrays = prepare_scene(scans[scene], annotations[scene], class_map, str(scan2cad_file))
        except ValueError as err:
            report.failed[scene] = str(err)
            continue
        write_cache(target, arrays)
        report.written.append(scene)

    for split in SPLITS:
        source = splits_dir / "scan2cad" / f"scannetv2_{split}.txt"
        if source.exists():
            (out_dir / f"{split}.txt").write_text(source.read_text())
    return report
