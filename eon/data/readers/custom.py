"""Your own data: the folder layout, the label format, `eon prepare custom`, and `CustomDataset`.

Layout (docs/custom_data.md has the full description)::

    my_data/
      classes.txt              one class per line: NAME [SYMMETRY]
      points/<scene>.<ext>     one point cloud per scene
      labels/<scene>.txt       one object per line (an empty file: a scene without objects)
      train.txt val.txt test.txt   optional: scene names, one per line

Point clouds (`eon.data.io.pointcloud.read_point_cloud`): ``.ply``/``.pcd`` (numpy parsers that check the header against the body; RGB kept),
``.npy``/``.npz`` (an array [N, 3+F]), ``.bin`` (float32 rows of x, y, z + ``bin_features``
columns, default 1: x y z intensity), ``.las``/``.laz`` (laspy; RGB kept).

``classes.txt``: ``NAME [SYMMETRY]`` per line, label order = line order; SYMMETRY is the
object's rotational symmetry about its up axis, used by EON's orientation loss: ``none``
(default), ``2-fold`` (looks the same turned by 180 degrees), ``4-fold`` (90 degrees), ``round``
(any angle). ``#`` starts a comment; blank lines are skipped (in every file here).

Label line: ``CLASS CX CY CZ DX DY DZ YAW [SCORE]``, whitespace separated, in the point cloud's own
frame and units. (CX, CY, CZ) is the box centre; DX is the box's length along the object's
heading (its front), DY its width, DZ its height along the up axis; YAW (radians) turns the
+x axis into the heading, counter-clockwise about the up axis (right-hand rule). With z up (the
default) the heading is (cos YAW, sin YAW, 0); with ``--up-axis y`` it is (cos YAW, 0, -sin YAW).
SCORE (predictions) is optional in labels and ignored there, so predictions can be fed back as
labels. ``eon prepare custom`` converts everything into EON's scene frame (z up, metres; DESIGN.md)
by `points_to_scene` / `boxes_to_scene`; `eon predict` converts its results back.

Prepared folder (``--out``): ``<scene>.npz`` per good scene (`CACHE_KEYS`, scene frame), the split
lists ``train.txt``/``val.txt`` (``test.txt``), and ``dataset.json`` (`read_dataset_info`):
classes, symmetry, mean box sizes in metres, up axis, units, ``bin_features``.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from torch.utils.data import Dataset

from eon.data.classes import SYMMETRY_FOUR_FOLD, SYMMETRY_INFINITE, SYMMETRY_NONE, SYMMETRY_TWO_FOLD
from eon.data.io.pointcloud import EXTENSIONS, UNITS, read_point_cloud
from eon.data.readers.prepare import _readable_cache, progress_line, write_cache
from eon.data.readers.scan2cad import prepared_scenes, read_cache
from eon.data.readers.scannet import instance_from_boxes
from eon.data.schema import make_scene
from eon.export_runner import CHECKSUM_MARK, PREDICTIONS_HEADER, write_labels, written_unchanged  # noqa: F401
from eon.locks import release_pid_lock, take_pid_lock_or_refuse

SYMMETRY_WORDS = {"none": SYMMETRY_NONE, "2-fold": SYMMETRY_TWO_FOLD, "4-fold": SYMMETRY_FOUR_FOLD,
                  "round": SYMMETRY_INFINITE}
UP_AXES = ("z", "y")
SPLITS = ("train", "val", "test")
COLUMNS = ("class", "cx", "cy", "cz", "dx", "dy", "dz", "yaw", "score")
CACHE_KEYS = ("points", "features", "instance", "boxes", "labels", "symmetry", "fingerprint")
INFO_FILE = "dataset.json"
PREPARE_LOCK = ".prepare.lock"  # held in --out while `prepare_custom` writes it


# ---------------------------------------------------------------------------------------------
# classes and labels


def read_classes(path) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """``classes.txt`` -> (names, symmetry words), in label order; ValueError naming file and line."""
    path = Path(path)
    names, symmetry = [], []
    for number, tokens in _lines(path, "classes file"):
        where = f"{path}:{number}"
        if len(tokens) > 2:
            raise ValueError(f"{where}: expected NAME [SYMMETRY], got {len(tokens)} words")
        word = tokens[1] if len(tokens) == 2 else "none"
        if word not in SYMMETRY_WORDS:
            raise ValueError(f"{where}: unknown symmetry {word!r} for class {tokens[0]!r}; "
                             f"use one of {', '.join(SYMMETRY_WORDS)}")
        if tokens[0] in names:
            raise ValueError(f"{where}: class {tokens[0]!r} is listed twice (first on line "
                             f"{_line_of(path, tokens[0])})")
        names.append(tokens[0])
        symmetry.append(word)
    if not names:
        raise ValueError(f"{path}: no classes (one class name per line, optionally followed by its symmetry)")
    return tuple(names), tuple(symmetry)


def _line_of(path: Path, name: str) -> int:
    return next(n for n, tokens in _lines(path, "classes file") if tokens[0] == name)


def _lines(path: Path, what: str):
    """(line number, tokens) of the non-blank, non-comment lines of a text file."""
    try:
        text = path.read_text(encoding="utf-8-sig")  # a BOM (Windows editors) is not part of line 1
    except FileNotFoundError:
        raise ValueError(f"{path}: no such {what}") from None
    except UnicodeDecodeError as err:
        raise ValueError(f"{path}: not a text file (byte {err.start} is not UTF-8)") from None
    except OSError as err:
        raise ValueError(f"{path}: cannot read {what} ({err.strerror or err})") from None
    for number, line in enumerate(text.splitlines(), 1):
        tokens = line.split("#", 1)[0].split()
        if tokens:
            yield number, tokens


@dataclass
class LabelFile:
    """One label file: boxes float64 [K,7] and scores [K] (NaN where absent) in the file's frame,
    labels int64 [K] (indices into the classes), source line of each box, and the problems found
    (``file:line: message``; the boxes of bad lines are left out)."""

    boxes: np.ndarray
    labels: np.ndarray
    scores: np.ndarray
    lines: list[int]
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def parse_labels(path, classes, need_scores: bool = False) -> LabelFile:
    """Read a label (or, ``need_scores``, a predictions) file, collecting one problem per bad line."""
    path = Path(path)
    boxes, labels, scores, lines, problems, warnings = [], [], [], [], [], []
    for number, tokens in _lines(path, "label file"):
        problem = _label_problem(tokens, classes, need_scores)
        if problem:
            problems.append(f"{path}:{number}: {problem}")
            continue
        boxes.append([float(t) for t in tokens[1:8]])
        if abs(boxes[-1][6]) > 2 * math.pi and not warnings:
            warnings.append(f"{path}:{number}: yaw {tokens[7]} is beyond 2 pi: yaw is in radians (degrees?)")
        labels.append(list(classes).index(tokens[0]))
        scores.append(float(tokens[8]) if len(tokens) == 9 else math.nan)
        lines.append(number)
    return LabelFile(np.array(boxes, np.float64).reshape(-1, 7), np.array(labels, np.int64),
                     np.array(scores, np.float64), lines, problems, warnings)


def read_labels(path, classes, need_scores: bool = False) -> LabelFile:
    """`parse_labels`, raising the first problem as a ValueError (``file:line: message``)."""
    parsed = parse_labels(path, classes, need_scores)
    if parsed.problems:
        raise ValueError(parsed.problems[0])
    return parsed


def _label_problem(tokens: list[str], classes, need_scores: bool) -> str | None:
    if len(tokens) not in (8, 9) or (need_scores and len(tokens) == 8):
        expected = "9 values: CLASS CX CY CZ DX DY DZ YAW SCORE" if need_scores else \
            "8 values: CLASS CX CY CZ DX DY DZ YAW (and optionally a SCORE)"
        return f"expected {expected}; got {len(tokens)}"
    if tokens[0] not in classes:
        close = difflib.get_close_matches(tokens[0], classes, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        return f"unknown class {tokens[0]!r}{hint}; the classes file has {', '.join(classes)}"
    values = []
    for name, token in zip(COLUMNS[1:], tokens[1:]):
        try:
            values.append(float(token))
        except ValueError:
            return f"{name} {token!r} is not a number"
        if not math.isfinite(values[-1]):
            return f"{name} is {token} (NaN/inf)"
    if min(values[3:6]) <= 0:
        return f"degenerate box: size {values[3]:g} x {values[4]:g} x {values[5]:g} (DX, DY and DZ must be > 0)"
    return None


# ---------------------------------------------------------------------------------------------
# frames


def _file_to_scene(up_axis: str) -> np.ndarray:
    """[3,3] rotation from the file's axes to the scene frame (z up); y up: (x, y, z) -> (x, -z, y)."""
    if up_axis not in UP_AXES:
        raise ValueError(f"up axis must be one of {', '.join(UP_AXES)}, got {up_axis!r}")
    return np.eye(3) if up_axis == "z" else np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])


def _scale(units: str) -> float:
    if units not in UNITS:
        raise ValueError(f"units must be one of {', '.join(UNITS)}, got {units!r}")
    return UNITS[units]


def points_to_scene(points, up_axis: str = "z", units: str = "m") -> np.ndarray:
    """float32 [N,3]: the file's points [N,3] in the scene frame (z up, metres)."""
    return (np.asarray(points, np.float64) @ _file_to_scene(up_axis).T * _scale(units)).astype(np.float32)


def points_from_scene(points, up_axis: str = "z", units: str = "m") -> np.ndarray:
    """The inverse of `points_to_scene` (float64 [N,3] in the file's frame and units)."""
    return np.asarray(points, np.float64) @ _file_to_scene(up_axis) / _scale(units)


def boxes_to_scene(boxes, up_axis: str = "z", units: str = "m") -> np.ndarray:
    """float64 [K,7]: label boxes (file frame) in the scene frame. The up-axis rotation maps
    the file's up axis onto +z, so sizes and yaw keep their meaning; only units scale."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 7)
    scale = _scale(units)
    return np.concatenate([boxes[:, :3] @ _file_to_scene(up_axis).T * scale, boxes[:, 3:6] * scale, boxes[:, 6:]], 1)


def boxes_from_scene(boxes, up_axis: str = "z", units: str = "m") -> np.ndarray:
    """The inverse of `boxes_to_scene`."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 7)
    scale = _scale(units)
    return np.concatenate([boxes[:, :3] @ _file_to_scene(up_axis) / scale, boxes[:, 3:6] / scale, boxes[:, 6:]], 1)


def scale_problem(points, boxes=None) -> str | None:
    """Why a scene-frame cloud (and its boxes) looks like millimetres read as metres, or None.

    Signs: the middle 98% of the points spans more than 1 km, or the median object is over 20 m.
    """
    points = np.asarray(points)
    span = float((np.percentile(points, 99, axis=0) - np.percentile(points, 1, axis=0)).max()) if len(points) else 0.0
    if span > 1000.0:
        return f"the cloud spans {span:.0f} m"
    if boxes is not None and len(boxes):
        size = float(np.median(np.asarray(boxes)[:, 3:6].max(1)))
        if size > 20.0:
            return f"its median object is {size:.0f} m long"
    return None


# ---------------------------------------------------------------------------------------------
# prepare


def list_clouds(folder, other_files: bool = True) -> tuple[dict[str, Path], list[str]]:
    """({scene name: cloud file} of ``folder``, problems): two clouds with one name are problems,
    and so are files of other kinds when ``other_files`` (else they are skipped); hidden files
    are skipped."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{folder}: point cloud folder does not exist")
    clouds, problems = {}, []
    for path in sorted(folder.iterdir()):
        if path.name.startswith(".") or path.is_dir():
            continue
        try:
            path.name.encode("utf-8")
        except UnicodeEncodeError:
            shown = os.fsencode(path.name).decode("utf-8", "backslashreplace")
            problems.append(f"{folder}/{shown}: the file name is not valid UTF-8; rename it")
            continue
        if not path.exists():
            target = os.readlink(path) if path.is_symlink() else "?"
            problems.append(f"{path}: a broken symbolic link (to {target}: missing, or links that loop)")
            continue
        if path.suffix.lower() not in EXTENSIONS:
            if other_files:
                problems.append(f"{path}: not a point cloud file EON reads ({', '.join(EXTENSIONS)})")
        elif path.stem in clouds:
            problems.append(f"{path}: a second cloud for scene {path.stem!r} (also {clouds[path.stem].name})")
        else:
            clouds[path.stem] = path
    return clouds, problems


@dataclass
class CustomPrepareReport:
    """What `prepare_custom` did. ``failed``: scene -> its problems (``kept``: failed scenes whose
    earlier good version stays in the cache); ``problems``: every problem line, in order (those of
    no one scene, e.g. unmatched file names, too); ``stats``: the dataset summary."""

    out_dir: Path
    written: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, list[str]] = field(default_factory=dict)
    kept: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    splits: dict[str, int] = field(default_factory=dict)
    split_source: str = ""
    info: dict = field(default_factory=dict)
    points_per_object: dict[str, list[int]] = field(default_factory=dict)

    def summary(self) -> str:
        lines = list(self.problems)
        if lines:
            lines.append(f"{len(lines)} problem(s) above; fix them and rerun (finished scenes are skipped)")
        prepared = len(self.written) + len(self.skipped)
        line = (f"{prepared} scenes prepared in {self.out_dir} ({len(self.written)} written, "
                f"{len(self.skipped)} already done), {len(self.failed)} failed")
        if self.kept:
            line += f" ({len(self.kept)} of them keep their earlier good version: {', '.join(self.kept)})"
        lines.append(line)
        lines.append("splits: " + ", ".join(f"{s} {n}" for s, n in self.splits.items()) + f" ({self.split_source})")
        info = self.info
        if info:
            lines.append(f"frame: {info['up_axis']} up, {info['units']} -> scene frame (z up, metres)")
            header = ("class", "symmetry", "objects", "points/object min", "median", "max", "mean size (m)")
            rows = []
            for name, sym, size in zip(info["classes"], info["symmetry"], info["mean_sizes"]):
                counts = self.points_per_object.get(name, [])
                stats = [str(int(f(counts))) if counts else "-" for f in (np.min, np.median, np.max)]
                rows.append((name, sym, str(len(counts)), *stats,
                             " x ".join(f"{v:.2f}" for v in size) if counts else "- (no objects: 1 x 1 x 1)"))
            widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
            for row in [header, *rows]:
                lines.append("  ".join(c.ljust(w) if i in (0, 1) else c.rjust(w)
                                       for i, (c, w) in enumerate(zip(row, widths))).rstrip())
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)

    __str__ = summary


def default_classes_file(labels_dir) -> Path:
    """``classes.txt`` in the dataset folder: the labels folder's parent."""
    return Path(labels_dir).resolve().parent / "classes.txt"


def prepare_custom(points_dir, labels_dir, out_dir, classes_file=None, splits_dir=None, up_axis: str = "z",
                   units: str = "m", bin_features: int = 1, progress: bool = True) -> CustomPrepareReport:
    """Validate a custom dataset and write its prepared folder (see the module docstring).

    ``classes_file`` defaults to `default_classes_file`, ``splits_dir`` (train/val/test.txt) to
    the labels folder's parent. Every problem is one line ``file[:line]: message`` in the report
    and its scene is not written; a scene whose cloud and label file are unchanged since it was
    prepared (same options, same classes) is skipped, so a rerun does only what is new, changed
    or failed, and a failed rerun of a scene keeps its earlier good version. Raises ValueError
    for what stops everything (a missing folder, a bad classes file, unknown options).
    """
    points_dir, labels_dir, out_dir = Path(points_dir), Path(labels_dir), Path(out_dir)
    classes_file = Path(classes_file) if classes_file is not None else default_classes_file(labels_dir)
    splits_dir = Path(splits_dir) if splits_dir is not None else labels_dir.resolve().parent
    _file_to_scene(up_axis)  # raise at once on an unknown up axis or unit
    _scale(units)
    if bin_features < 0:
        raise ValueError(f"bin_features must be >= 0, got {bin_features}")
    if not labels_dir.is_dir():
        raise ValueError(f"{labels_dir}: label folder does not exist")
    classes, symmetry = read_classes(classes_file)
    clouds, problems = list_clouds(points_dir)
    label_files = {p.stem: p for p in sorted(labels_dir.glob("*.txt")) if not p.name.startswith(".")}
    report = CustomPrepareReport(out_dir, problems=problems)
    for name in sorted(set(label_files) - set(clouds)):
        report.problems.append(f"{label_files[name]}: no point cloud for scene {name!r} in {points_dir}")
    for name in sorted(set(clouds) - set(label_files)):
        report.problems.append(f"{clouds[name]}: no label file {labels_dir / (name + '.txt')} "
                               "(an empty label file means a scene without objects)")
    scenes = sorted(set(clouds) & set(label_files))
    if not scenes:
        raise ValueError(f"{points_dir}, {labels_dir}: no scene has both a point cloud and a label file"
                         + (f" ({report.problems[0]})" if report.problems else ""))
    splits, report.split_source = _read_splits(splits_dir, scenes, report.problems)
    both = sorted(set(splits.get("train", ())) & set(splits.get("val", ())))
    if both and "fewer than 5 scenes" not in report.split_source:
        report.warnings.append(f"{len(both)} scene(s) are in both train.txt and val.txt ({', '.join(both[:3])}"
                               f"{', ...' if len(both) > 3 else ''}): validating on them measures memory, not detection")

    out_dir.mkdir(parents=True, exist_ok=True)
    lock = out_dir / PREPARE_LOCK
    take_pid_lock_or_refuse(lock, f"{out_dir}: another `eon prepare custom` (pid {{pid}}) is writing this folder; "
                                  "wait for it to finish, or give another --out")
    try:  # dataset.json goes first and comes back last: a run killed half way (scenes of two class
        # lists, say) leaves no folder to train on
        (out_dir / INFO_FILE).unlink(missing_ok=True)
        options = {"up_axis": up_axis, "units": units, "bin_features": bin_features,
                   "classes": list(classes), "symmetry": list(symmetry)}
        scale_flags = []
        for i, scene in enumerate(scenes):
            if progress:
                progress_line("prepare custom", i + 1, len(scenes), scene)
            target = out_dir / f"{scene}.npz"
            fingerprint = _fingerprint(clouds[scene], label_files[scene], options)
            if target.exists() and _cache_fingerprint(target) == fingerprint:
                report.skipped.append(scene)
                continue
            arrays, scene_problems, scene_warnings = _prepare_scene(clouds[scene], label_files[scene], classes,
                                                                    symmetry, options)
            report.warnings += scene_warnings
            if scene_problems:
                report.failed[scene] = scene_problems
                report.problems += scene_problems
                if target.exists() and _readable_cache(target):
                    report.kept.append(scene)
                continue
            arrays["fingerprint"] = np.array(fingerprint)
            colours = arrays["features"][:, :3]
            if colours.shape[1] == 3 and colours.size and 1 < colours.max() <= 255 and colours.min() >= 0:
                report.warnings.append(f"{clouds[scene]}: its first 3 feature columns span [0, {colours.max():g}], like "
                                       "8-bit RGB; colour models (data.use_color) need RGB in [0, 1]: divide by 255")
            reason = scale_problem(arrays["points"], arrays["boxes"])
            if reason:
                scale_flags.append(f"{clouds[scene].name}: {reason}")
            write_cache(target, arrays)
            report.written.append(scene)

        prepared = [s for s in scenes if (out_dir / f"{s}.npz").exists()]
        for split, names in splits.items():
            _write_text(out_dir / f"{split}.txt", "".join(f"{n}\n" for n in names))
            report.splits[split] = len(set(names) & set(prepared))
        report.info, report.points_per_object = _dataset_info(out_dir, prepared, classes, symmetry, options)
        _write_text(out_dir / INFO_FILE, json.dumps(report.info, indent=2) + "\n")
        if scale_flags and units == "m":
            report.warnings.append(f"{len(scale_flags)} scene(s) look like millimetres read as metres "
                                   f"({scale_flags[0]}); if so, rerun with --units mm")
        return report
    finally:
        release_pid_lock(lock)


def _read_splits(splits_dir: Path, scenes: list[str], problems: list[str]) -> tuple[dict[str, list[str]], str]:
    """{split: scene names} from ``<splits_dir>/{train,val,test}.txt`` (without train.txt: the
    scenes of no other list); without any, every fifth scene (sorted by name) is held out for val
    (val = train below 5 scenes)."""
    files = {s: splits_dir / f"{s}.txt" for s in SPLITS if (splits_dir / f"{s}.txt").is_file()}
    if not files:
        if len(scenes) < 5:
            return {"train": scenes, "val": scenes}, "no split files; fewer than 5 scenes, so val = train"
        val = scenes[4::5]
        train = [s for s in scenes if s not in set(val)]
        return {"train": train, "val": val}, "no split files; every fifth scene held out for val"
    known, splits = set(scenes), {}
    for split, path in files.items():
        splits[split] = []
        for number, tokens in _lines(path, "split file"):
            if len(tokens) != 1 or tokens[0] not in known:
                what = f"{len(tokens)} words" if len(tokens) != 1 else f"no scene named {tokens[0]!r}"
                awkward = [s for s in scenes if "#" in s or len(s.split()) != 1]
                hint = (f"; scene names with spaces or '#' ({awkward[0]!r}) cannot be listed in split files: "
                        "rename them" if awkward else "")
                problems.append(f"{path}:{number}: {what} (one scene name per line, a name of points/ and labels/"
                                f"{hint})")
            elif tokens[0] not in splits[split]:
                splits[split].append(tokens[0])
    taken = {n for names in splits.values() for n in names}
    if "train" not in splits:  # the scenes of no other split
        splits["train"] = [s for s in scenes if s not in taken]
    splits.setdefault("val", [])
    return splits, "from " + ", ".join(p.name for p in files.values())


def _fingerprint(cloud: Path, labels: Path, options: dict) -> str:
    """What a prepared scene was made from: the cloud's size and time, the label file's content
    hash, and the options and classes (any change means the scene is prepared again)."""
    stat = cloud.stat()
    digest = hashlib.sha1(labels.read_bytes()).hexdigest()
    return json.dumps({"cloud": [cloud.name, stat.st_size, stat.st_mtime_ns], "labels": digest, **options},
                      sort_keys=True)


def _cache_fingerprint(path: Path) -> str | None:
    try:
        with np.load(path) as data:
            return str(data["fingerprint"]) if {"points", "boxes", "labels"} <= set(data.files) else None
    except Exception:  # noqa: BLE001 - an unreadable or foreign file is prepared again
        return None


def _prepare_scene(cloud: Path, label_path: Path, classes, symmetry, options: dict):
    """(cache arrays, problems, warnings) of one scene; problems: an unreadable, empty or NaN
    cloud, bad label lines, boxes without points (the cloud's problem, then every bad line)."""
    try:
        parsed = parse_labels(label_path, classes)
    except ValueError as err:  # not a text file
        parsed = LabelFile(np.zeros((0, 7)), np.zeros(0, np.int64), np.zeros(0), [], [str(err)])
    try:
        points, features = read_point_cloud(cloud, num_features=options["bin_features"], units=options["units"])
    except ValueError as err:
        return None, [str(err), *parsed.problems], parsed.warnings
    points = points_to_scene(points, options["up_axis"], options["units"])
    boxes = boxes_to_scene(parsed.boxes, options["up_axis"], options["units"]).astype(np.float32)
    instance = instance_from_boxes(points, boxes).numpy()
    counts = np.bincount(instance[instance >= 0], minlength=len(boxes))
    problems = list(parsed.problems)
    reason = scale_problem(points)
    if len(boxes) and (counts == 0).all() and reason:
        return None, problems + [f"{cloud}: no box of {label_path.name} has a point inside, and {reason}: is the "
                                 "cloud in millimetres or centimetres while the labels are in metres? Give both in "
                                 "one unit (--units mm|cm|m says which)"], parsed.warnings
    for k in np.flatnonzero(counts == 0):
        problems.append(f"{label_path}:{parsed.lines[k]}: no points of {cloud.name} are inside this "
                        f"{classes[parsed.labels[k]]} box (or only points of a smaller box within it)")
    if problems:
        return None, problems, parsed.warnings
    if features is None:
        features = np.zeros((len(points), 0), np.float32)
    return {
        "points": points,
        "features": features.astype(np.float32),
        "instance": instance.astype(np.int32),
        "boxes": boxes,
        "labels": parsed.labels,
        "symmetry": np.array([SYMMETRY_WORDS[symmetry[c]] for c in parsed.labels], np.int64),
    }, [], parsed.warnings


def _dataset_info(out_dir: Path, scenes: list[str], classes, symmetry, options: dict):
    """(dataset.json content, {class: points per object}) over the prepared scenes."""
    total, count = np.zeros((len(classes), 3)), np.zeros(len(classes))
    points_per_object = {name: [] for name in classes}
    for scene in scenes:
        data = read_cache(out_dir / f"{scene}.npz", ("boxes", "labels", "instance"))
        labels = data["labels"]
        np.add.at(total, labels, data["boxes"][:, 3:6])
        np.add.at(count, labels, 1)
        owned = np.bincount(data["instance"][data["instance"] >= 0], minlength=len(labels))
        for label, n in zip(labels.tolist(), owned.tolist()):
            points_per_object[classes[label]].append(n)
    mean = np.where(count[:, None] > 0, total / np.maximum(count, 1)[:, None], 1.0)
    info = {"format": "eon custom dataset 1", "classes": list(classes), "symmetry": list(symmetry),
            "mean_sizes": [[round(float(v), 4) for v in row] for row in mean],
            "up_axis": options["up_axis"], "units": options["units"], "bin_features": options["bin_features"],
            "scenes": len(scenes), "objects": {name: int(n) for name, n in zip(classes, count)}}
    return info, points_per_object


def _write_text(path: Path, text: str) -> None:
    temporary = path.parent / f".{path.name}.tmp"
    temporary.write_text(text)
    os.replace(temporary, path)


def read_dataset_info(root) -> dict:
    """``<root>/dataset.json`` written by `prepare_custom`, checked; ValueError naming the file."""
    path = Path(root) / INFO_FILE
    if not path.is_file():
        raise ValueError(f"{root}: no {INFO_FILE}: not a folder written by `eon prepare custom`, or its "
                         "prepare did not finish; run `eon prepare custom` (again)")
    try:
        info = json.loads(path.read_text())
        classes, sizes = list(info["classes"]), np.asarray(info["mean_sizes"], np.float64)
        up_axis, units, bin_features = info["up_axis"], info["units"], int(info["bin_features"])
        symmetry = list(info["symmetry"])
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise ValueError(f"{path}: malformed dataset description ({type(err).__name__}: {err}); "
                         "rerun `eon prepare custom`") from None
    if (not classes or sizes.shape != (len(classes), 3) or not np.isfinite(sizes).all() or (sizes <= 0).any()
            or up_axis not in UP_AXES or units not in UNITS or len(symmetry) != len(classes)):
        raise ValueError(f"{path}: inconsistent dataset description (classes, mean_sizes, up_axis, units); "
                         "rerun `eon prepare custom`")
    return info


# ---------------------------------------------------------------------------------------------
# the dataset, and evaluating label folders


class CustomDataset(Dataset):
    """Scenes prepared by `prepare_custom`, in the scene frame (z up, metres).

    ``split``: "train", "val", "test" (the lists in the prepared folder) or None (every scene).
    ``num_features``: feature columns each scene gives (e.g. 3 for RGB; ValueError naming the
    scene when it has fewer); None: all of the file's. Item: a scene (eon.data.schema).
    """

    def __init__(self, root, split: str | None = None, num_features: int | None = None):
        self.root = Path(root)
        info = read_dataset_info(self.root)
        self.classes = tuple(info["classes"])
        self.num_features = num_features
        self.scenes = prepared_scenes(self.root, split)

    def __len__(self) -> int:
        return len(self.scenes)

    def __getitem__(self, index: int):
        path = self.root / f"{self.scenes[index]}.npz"
        data = read_cache(path, CACHE_KEYS[:-1])
        features = data["features"]
        if self.num_features is not None:
            if features.shape[1] < self.num_features:
                raise ValueError(f"{path}: the scene has {features.shape[1]} feature column(s), the model takes "
                                 f"{self.num_features} (data.use_color needs RGB)")
            features = features[:, : self.num_features]
            if self.num_features == 3 and features.size and (features.min() < 0 or features.max() > 1):
                raise ValueError(f"{path}: RGB features must be in [0, 1] (first 3 feature columns), as `eon predict` "
                                 f"needs them; these span [{features.min():g}, {features.max():g}]: divide 8-bit "
                                 "colours by 255 and prepare again")
        return make_scene(data["points"], features, data["instance"].astype(np.int64), data["boxes"],
                          data["labels"], data["symmetry"], scene_index=index, source=str(path),
                          num_classes=len(self.classes))


# ---------------------------------------------------------------------------------------------
# an example dataset


EXAMPLE_SYMMETRY = {"trash_bin": "round", "table": "2-fold", "bathtub": "2-fold"}  # the rest: none


def write_example_dataset(out_dir, num_scenes: int = 10, up_axis: str = "z", units: str = "m",
                          formats=(".ply",), seed: int = 0) -> Path:
    """Write procedural rooms (`eon.data.synthetic.indoor.ProceduralIndoor`, train split) in the custom
    layout: ``classes.txt``, ``points/``, ``labels/``, ``train.txt``/``val.txt`` (the last fifth
    held out) under ``out_dir``, clouds and boxes in the ``up_axis`` frame and ``units``.
    Scene i is written in ``formats[i % len(formats)]`` (.ply .pcd .npy .npz .bin .las .laz; .bin
    rows are x y z intensity with intensity 1). A template to copy, and what the tests train on.
    """
    from eon.data.classes import SCAN2CAD_CLASSES
    from eon.data.synthetic.indoor import ProceduralIndoor

    out_dir = Path(out_dir)
    formats = tuple(f if f.startswith(".") else f".{f}" for f in formats)
    unknown = [f for f in formats if f not in EXTENSIONS]
    if unknown or not formats or num_scenes < 1:
        raise ValueError(f"need num_scenes >= 1 and formats among {', '.join(EXTENSIONS)}, got {num_scenes}, {formats}")
    (out_dir / "points").mkdir(parents=True, exist_ok=True)
    (out_dir / "labels").mkdir(exist_ok=True)
    _write_text(out_dir / "classes.txt", "# NAME SYMMETRY (none, 2-fold, 4-fold, round)\n" + "".join(
        f"{name} {EXAMPLE_SYMMETRY.get(name, 'none')}\n" for name in SCAN2CAD_CLASSES))
    rooms = ProceduralIndoor("train", num_scenes, seed=seed)
    names = [f"room_{i:03d}" for i in range(num_scenes)]
    for i, name in enumerate(names):
        scene = rooms[i]
        points = points_from_scene(scene["points"].numpy(), up_axis, units)
        boxes = boxes_from_scene(scene["gt", "boxes"].numpy(), up_axis, units)
        write_cloud(out_dir / "points" / f"{name}{formats[i % len(formats)]}", points)
        write_labels(out_dir / "labels" / f"{name}.txt", boxes, scene["gt", "labels"].numpy(), SCAN2CAD_CLASSES,
                     header=f"CLASS CX CY CZ DX DY DZ YAW ({up_axis} up, {units})")
    held_out = max(1, num_scenes // 5) if num_scenes > 1 else 0
    _write_text(out_dir / "train.txt", "".join(f"{n}\n" for n in names[: num_scenes - held_out]))
    _write_text(out_dir / "val.txt", "".join(f"{n}\n" for n in (names[num_scenes - held_out:] or names)))
    return out_dir


def write_cloud(path, points) -> Path:
    """Write points [N,3] in the format of ``path``'s extension (see `write_example_dataset`)."""
    path, points = Path(path), np.asarray(points, np.float64)
    suffix = path.suffix.lower()
    if suffix in (".ply", ".pcd"):
        from eon.data.io.pointcloud import _import_open3d

        o3d = _import_open3d()
        o3d.io.write_point_cloud(str(path), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)))
    elif suffix == ".npy":
        np.save(path, points.astype(np.float32))
    elif suffix == ".npz":
        np.savez(path, points=points.astype(np.float32))
    elif suffix == ".bin":
        np.concatenate([points, np.ones((len(points), 1))], 1).astype("<f4").tofile(path)
    elif suffix in (".las", ".laz"):
        import laspy

        header = laspy.LasHeader(point_format=0, version="1.2")
        header.scales, header.offsets = [1e-4] * 3, np.floor(points.min(0))
        las = laspy.LasData(header)
        las.x, las.y, las.z = points.T
        las.write(path)
    else:
        raise ValueError(f"{path}: cannot write point clouds as {suffix!r}")
    return path
