"""The `eon` command line. Each subcommand is a thin wrapper over a library function.

Errors a user can fix (bad config, missing file, bad shapes, NaN points, a checkpoint that does
not match the config) print one clear line and exit with status 2.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
from pathlib import Path


def _number(text: str, kind: type, accept, wanted: str):
    """Parse ``text`` as ``kind`` and check it with ``accept``; argparse's error says ``wanted``."""
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be {wanted}, got {text!r}") from None
    if not accept(value):  # NaN fails every comparison, so it is refused too
        raise argparse.ArgumentTypeError(f"must be {wanted}, got {text}")
    return value


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1 (a count of steps, scenes or rotations)."""
    return _number(text, int, lambda v: v >= 1, "a positive integer")


def nonnegative_int(text: str) -> int:
    """argparse type: an integer >= 0 (a count of restarts or feature columns)."""
    return _number(text, int, lambda v: v >= 0, "an integer >= 0")


def nonnegative_float(text: str) -> float:
    """argparse type: a finite number >= 0 (a tolerance)."""
    return _number(text, float, lambda v: math.isfinite(v) and v >= 0, "a finite number >= 0")


def probability(text: str) -> float:
    """argparse type: a number in [0, 1] (a score threshold)."""
    return _number(text, float, lambda v: 0.0 <= v <= 1.0, "a number in [0, 1]")


def iou_threshold(text: str) -> float:
    """argparse type: an IoU threshold in (0, 1)."""
    return _number(text, float, lambda v: 0.0 < v < 1.0, "a number in (0, 1)")



# Output flags of each command: files it writes, and folders it writes into. They are checked
# before any work starts, so a bad path is one line at once, not a traceback after an hour.
# (`eon predict` on a folder writes one file per scene: its file flags name folders then.)
OUTPUT_FILES = {"eval": ("out",), "predict": ("out", "rrd", "ply"), "show": ("out",), "export": ("out",)}
OUTPUT_DIRS = {"train": ("out",), "launch": ("out",), "demo": ("out",), "prepare": ("out",),
               "predict": ("label_2", "labels"), "example-data": ("out",)}


def check_output_paths(args) -> None:
    """ValueError naming the flag when an output cannot be written where asked: a file flag that
    names a directory, a folder flag that names a file, a path under a file, or an existing
    folder above it that is not writable."""
    files, dirs = OUTPUT_FILES.get(args.command, ()), OUTPUT_DIRS.get(args.command, ())
    if args.command == "predict" and Path(args.input).is_dir():
        files, dirs = (), files + dirs
    for kind, names in (("file", files), ("directory", dirs)):
        for name in names:
            value = getattr(args, name, None)
            if value is None:
                continue
            flag, path = f"--{name.replace('_', '-')}", Path(value)
            if kind == "file" and path.is_dir():
                raise ValueError(f"{flag} {value} is a directory; give the name of a file to write")
            if kind == "directory" and path.exists() and not path.is_dir():
                raise ValueError(f"{flag} {value} is a file; give a directory (it is created if missing)")
            existing = next((p for p in [path, *path.parents] if p.exists()), Path("."))
            if existing != path and not existing.is_dir():
                raise ValueError(f"{flag} {value}: {existing} is a file, not a directory")
            target = path if path.exists() else existing
            if not os.access(target if target.is_dir() else target.parent, os.W_OK):
                raise ValueError(f"{flag} {value}: {target if target.is_dir() else target.parent} is not writable")


# the flags of each command that name files or folders it reads (positional arguments included)
INPUT_PATHS = {"eval": ("config", "checkpoint", "predictions", "labels", "classes"),
               "predict": ("input", "checkpoint", "config", "calib"),
               "prepare": ("scans", "scan2cad", "splits", "points", "labels", "classes"),
               "show": ("dataset",), "train": ("config",), "launch": ("config",), "export": ("config", "checkpoint")}


def refuse_outputs_over_inputs(args) -> None:
    """ValueError when an output flag would destroy an input: the same file (hard and symbolic
    links count), a folder containing an input, or an existing file inside an input folder.
    One check for every command (issue 28: `predict DIR --ply DIR`, `eval --out CHECKPOINT`,
    `prepare custom --out` over the points folder each destroyed their input)."""
    outputs = OUTPUT_FILES.get(args.command, ()) + OUTPUT_DIRS.get(args.command, ())
    inputs = {name: Path(getattr(args, name)) for name in INPUT_PATHS.get(args.command, ())
              if isinstance(getattr(args, name, None), str) and Path(getattr(args, name)).exists()}
    for out in outputs:
        value = getattr(args, out, None)
        if not value:
            continue
        target = Path(value)
        for name, source in inputs.items():
            kind = "folder" if source.is_dir() else "file"
            what = {"input": f"the input {'cloud' if kind == 'file' else 'folder'}", "dataset": "the dataset",
                    "config": "the config file"}.get(
                name, f"the --{name.replace('_', '-')} {kind} ({source})")
            flag = f"--{out.replace('_', '-')} {value}"
            if target.exists() and os.path.samefile(target, source):
                raise ValueError(f"{flag} is {what}: refusing to overwrite it")
            if source.resolve().is_relative_to(target.resolve()):
                raise ValueError(f"{flag} contains {what}: writing there could overwrite it; choose another folder")
            if source.is_dir() and target.is_file() and target.resolve().is_relative_to(source.resolve()):
                raise ValueError(f"{flag} is a file inside {what}: refusing to overwrite an input")
    if args.command == "example-data" and Path(args.out).is_dir() and any(Path(args.out).iterdir()):
        raise ValueError(f"--out {args.out} is not empty: example-data writes a whole dataset (classes.txt, "
                         "points/, labels/, splits) and would overwrite what is there; give a new or empty folder")


def _experiment(args):
    from eon.experiment import load_experiment

    return load_experiment(args.config, args.overrides)


def cmd_configs(args) -> int:
    from eon.config import load_yaml
    from eon.experiment import shipped_configs

    for path in shipped_configs():
        description = str(load_yaml(path).get("description", "")).strip().splitlines()
        print(f"{path.stem:<36} {description[0] if description else ''}")
    return 0


def cmd_train(args) -> int:
    from eon.pipeline import train
    from eon.telemetry import open_telemetry
    from eon.train.distributed import cleanup_distributed

    config = _experiment(args)
    run_dir = Path(args.out or Path("runs") / config.name)
    telemetry = open_telemetry(config.telemetry) if config.telemetry.enabled else None
    try:
        summary = train(config, run_dir, resume="auto" if args.resume else False, max_steps=args.max_steps,
                        telemetry=telemetry)
    finally:
        if telemetry is not None:
            telemetry.close()
        cleanup_distributed()  # a torchrun worker leaves its process group before it exits
    if summary.get("stopped_by_signal"):
        # reached when the signal's own handler does nothing (a parent that ignores SIGINT):
        # say so and fail, never report a stopped run as done (issue 28 item 17)
        number = int(summary["stopped_by_signal"])
        print(f"stopped by signal {signal.Signals(number).name} after {summary['step']} steps; the last "
              f"checkpoint is in {run_dir} (continue with --resume)", file=sys.stderr)
        return 128 + number
    print(f"trained {summary['step']} steps; run directory {run_dir}")
    return 0


def cmd_eval(args) -> int:
    from eon.pipeline import evaluate, eval_datasets, format_results, load_detector, write_json

    if args.predictions or args.labels:
        return eval_folders(args)
    if args.config is None or args.checkpoint is None:
        raise ValueError("give a config and --checkpoint (a model), or --predictions DIR --labels DIR (files)")
    config = _experiment(args)
    detector = load_detector(config, args.checkpoint, device=args.device)
    results = {}
    for split, dataset in eval_datasets(config).items():
        results[split] = evaluate(detector, dataset, config, max_scenes=args.max_scenes)
        print(f"{config.name} on {config.data.dataset}/{split} ({len(dataset)} scenes)")
        print(format_results(results[split], config))
    if args.out:
        write_json(args.out, results)
        print(f"wrote {args.out}")
    return 0


def eval_folders(args) -> int:
    """`eon eval --predictions DIR --labels DIR`: score label files, no model involved."""
    from eon.eval.folders import evaluate_label_folders
    from eon.eval.indoor import format_table
    from eon.pipeline import write_json

    if not (args.predictions and args.labels):
        raise ValueError("--predictions DIR and --labels DIR go together (the folders of <scene>.txt to compare)")
    if args.config is not None or args.checkpoint is not None or args.overrides:
        raise ValueError("--predictions/--labels evaluate files: give no config, overrides or --checkpoint with them")
    results, scenes, unpredicted = evaluate_label_folders(args.predictions, args.labels, args.classes, args.up_axis,
                                                          args.iou)
    names = list(results[f"AP@{args.iou[0]:g}"])  # class names, in the classes file's order
    print(f"{args.predictions} against {args.labels} ({len(scenes)} scenes"
          + (f"; {len(unpredicted)} labelled scenes have no predictions and are left out)" if unpredicted else ")"))
    print(format_table(results, names, "predictions"))
    if args.out:
        write_json(args.out, results)
        print(f"wrote {args.out}")
    return 0


def cmd_verify(args) -> int:
    from eon.pipeline import load_detector
    from eon.verify import TURN_ANGLES_DEG, probe_batch, verify

    config = _experiment(args)
    detector = load_detector(config, args.checkpoint)
    n = args.rotations or (config.model.num_rotations if config.model.num_rotations > 1 else 4)
    batch = probe_batch(config, args.scenes)
    angles = TURN_ANGLES_DEG if args.turn_angles is None else tuple(args.turn_angles)
    report = verify(detector, batch, n, tolerance=args.tolerance, angles_deg=angles)
    backbone = getattr(config.model, "backbone", "pointnet2")  # PointRCNN configs: always PointNet++
    print(report.format(f"{config.name} ({config.model.detector}, {backbone} backbone)"))
    return 0 if report.passed else 1


def cmd_predict(args) -> int:
    from eon.predict import predict_file, predict_folder

    if Path(args.input).is_dir():
        if args.calib is not None:
            raise ValueError("--calib is one frame's calibration; for a folder of scans, --label-2 finds each "
                             "frame's calib/<frame>.txt beside the velodyne folder")
        done, failed = predict_folder(
            args.checkpoint, args.input, out=args.out, config=args.config, rrd=args.rrd, ply=args.ply,
            overrides=args.overrides, score_threshold=args.score_threshold, num_features=args.features,
            label_2=args.label_2, labels=args.labels)
        for reason in failed.values():
            print(f"eon predict: error: {reason}", file=sys.stderr)
        written = [f"--{name.replace('_', '-')} {getattr(args, name)}" for name in ("labels", "out", "ply", "rrd", "label_2")
                   if getattr(args, name) is not None]
        print(f"predicted {len(done)} scenes ({len(failed)} failed); wrote {', '.join(written)}")
        return 1 if failed else 0
    predict_file(args.checkpoint, args.input, out=args.out, config=args.config, rrd=args.rrd, ply=args.ply,
                 overrides=args.overrides, score_threshold=args.score_threshold, num_features=args.features,
                 calib=args.calib, label_2=args.label_2, labels=args.labels)
    return 0


def cmd_export(args) -> int:
    from eon.export import export_file

    check = export_file(args.config, args.checkpoint, args.out, args.overrides, args.rotations)
    runner = Path(__file__).resolve().parent / "export_runner.py"
    print(f"wrote {args.out}\n{check.format()}\nrun it with torch alone (copy the runner beside it): "
          f"python {runner} {args.out} CLOUD.ply [--labels DIR]")
    return 0


def cmd_demo(args) -> int:
    from eon.demo import run_demo

    run_demo(out_dir=Path(args.out), quick=args.quick, seed=args.seed)
    return 0


def cmd_prepare(args) -> int:
    from eon.data.readers.prepare import prepare_scannet

    report = prepare_scannet(args.scans, args.scan2cad, args.out, splits_dir=args.splits)
    print(report)
    return 0 if not getattr(report, "failed", None) else 1


def cmd_prepare_custom(args) -> int:
    from eon.data.readers.custom import prepare_custom

    report = prepare_custom(args.points, args.labels, args.out, classes_file=args.classes, splits_dir=args.splits,
                            up_axis=args.up_axis, units=args.units, bin_features=args.features)
    print(report)
    return 1 if report.problems else 0


def cmd_example_data(args) -> int:
    from eon.data.readers.custom import write_example_dataset

    out = write_example_dataset(args.out, args.scenes, up_axis=args.up_axis, units=args.units, formats=args.format)
    print(f"wrote {args.scenes} procedural rooms in the custom layout to {out} "
          f"(classes.txt, points/, labels/, train.txt, val.txt; {args.up_axis} up, {args.units})")
    return 0


def cmd_show(args) -> int:
    from eon.show import show

    path = show(args.dataset, index=args.index, out_rrd=args.out)
    print(f"wrote {path}")
    return 0


def cmd_monitor(args) -> int:
    from services.monitor import main as monitor_main

    return monitor_main(args.monitor_args)


def cmd_runs(args) -> int:
    from eon.runs import runs_report

    print(runs_report(args.run_dirs, plot=args.plot))
    return 0


def cmd_launch(args) -> int:
    from eon.train.distributed import launch

    _experiment(args)  # a bad config or override is one line here, not one per rank
    argv = ["train", args.config, *args.overrides]
    if args.out:
        argv += ["--out", args.out]
    if args.resume:
        argv.append("--resume")
    return launch(args.nproc, argv, max_restarts=args.max_restarts)


class _Parser(argparse.ArgumentParser):
    """argparse, whose errors say when a file name starting with '-' was read as an option."""

    def parse_known_args(self, args=None, namespace=None):
        self._given = list(sys.argv[1:] if args is None else args)
        return super().parse_known_args(args, namespace)

    def error(self, message):
        from eon.data.io.pointcloud import EXTENSIONS

        dashed = [a for a in getattr(self, "_given", ()) if a.startswith("-") and not a.startswith("--")
                  and (Path(a).exists() or Path(a).suffix.lower() in (*EXTENSIONS, ".yaml", ".pt"))]
        if dashed:
            message += f" ({dashed[0]!r} starts with '-', so it was read as an option: write ./{dashed[0]})"
        super().error(message)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="eon", description="Rotationally equivariant 3D object detection (EON).")
    sub = parser.add_subparsers(dest="command", required=True)

    def config_args(p, checkpoint: str | None = None):
        p.add_argument("config", help="a config file or the name of a shipped config (`eon configs`)")
        p.add_argument("overrides", nargs="*", help="key=value overrides, e.g. train.epochs=2")
        if checkpoint == "required":
            p.add_argument("--checkpoint", required=True)
        elif checkpoint == "optional":
            p.add_argument("--checkpoint", default=None, help="weights to load (default: random init)")

    p = sub.add_parser("configs", help="list the shipped configs")
    p.set_defaults(func=cmd_configs)

    p = sub.add_parser("train", help="train a detector")
    config_args(p)
    p.add_argument("--out", help="run directory (default runs/<config name>)")
    p.add_argument("--resume", action="store_true", help="continue from the run directory's last checkpoint")
    p.add_argument("--max-steps", type=positive_int, default=None, help="stop after this many optimizer steps")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("eval", help="evaluate a checkpoint, or a folder of predictions (mAP@0.25/0.5)")
    p.add_argument("config", nargs="?", default=None,
                   help="a config file or the name of a shipped config (`eon configs`); not with --predictions")
    p.add_argument("overrides", nargs="*", help="key=value overrides, e.g. data.root=prepared")
    p.add_argument("--checkpoint", default=None, help="the weights to evaluate (with a config)")
    p.add_argument("--predictions", default=None,
                   help="instead of a model: a folder of <scene>.txt predictions (CLASS CX CY CZ DX DY DZ YAW SCORE)")
    p.add_argument("--labels", default=None, help="with --predictions: the folder of <scene>.txt labels")
    p.add_argument("--classes", default=None, help="with --predictions: classes file (default: classes.txt "
                   "beside the labels folder)")
    p.add_argument("--up-axis", dest="up_axis", choices=("z", "y"), default="z",
                   help="with --predictions: the files' up axis (default z)")
    p.add_argument("--iou", nargs="+", type=iou_threshold, default=[0.25, 0.5], metavar="T",
                   help="with --predictions: 3D IoU thresholds (default 0.25 0.5)")
    p.add_argument("--out", help="write the metrics JSON here")
    p.add_argument("--max-scenes", type=positive_int, default=None)
    p.add_argument("--device", default="cpu")
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("verify", help="check the equivariance contract of a model")
    config_args(p, "optional")
    p.add_argument("--scenes", type=positive_int, default=2, help="procedural scenes to test")
    p.add_argument("--rotations", type=positive_int, default=None, help="order N of the rotation group to test")
    p.add_argument("--tolerance", type=nonnegative_float, default=1e-4)
    p.add_argument("--turn-angles", type=float, nargs="*", default=None, metavar="DEG",
                   help="angles to turn every object in place by (default 0 to 90 in steps of 7.5; none: skip)")
    p.set_defaults(func=cmd_verify)

    p = sub.add_parser("predict", help="detect objects in a point cloud file, or a folder of them")
    p.add_argument("input", help=".ply/.pcd, .bin (float32 Nx(3+F)), .npy/.npz, .las/.laz point cloud, "
                   "or a folder of them (then --out/--ply/--rrd name folders: one file per scene)")
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--config", default=None, help="config (default: the one stored with the checkpoint)")
    p.add_argument("--out", default=None, help="boxes JSON (default: print)")
    p.add_argument("--rrd", default=None, help="also write a rerun recording")
    p.add_argument("--ply", default=None, help="also write a PLY of the box wireframes")
    p.add_argument("--score-threshold", type=probability, default=0.3)
    p.add_argument("--features", type=nonnegative_int, default=None,
                   help="feature columns after x,y,z in a .bin file (default: 3 colour, 1 outdoor model, else 0)")
    p.add_argument("--calib", default=None,
                   help="outdoor: the frame's KITTI calib file (crops the scan to the camera's view)")
    p.add_argument("--label-2", dest="label_2", default=None,
                   help="outdoor: also write <input stem>.txt in KITTI label_2 format into this folder")
    p.add_argument("--labels", default=None,
                   help="also write <input stem>.txt into this folder in the label format of your own data "
                        "(CLASS CX CY CZ DX DY DZ YAW SCORE, the input's frame): edit it, train on it, "
                        "or score it with `eon eval --predictions`")
    p.add_argument("overrides", nargs="*", help="key=value config overrides")
    p.set_defaults(func=cmd_predict)

    p = sub.add_parser("export", help="write a trained detector as a torch.export program (.pt2) that runs with "
                       "torch alone (eon/export_runner.py)")
    config_args(p, "required")
    p.add_argument("--out", required=True, help="the .pt2 file to write")
    p.add_argument("--rotations", type=positive_int, default=None,
                   help="order N of the rotation group to check the program on (default: the model's, else 4)")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("demo", help="train EON-VoteNet and VoteNet on procedural scenes and compare")
    p.add_argument("--out", default="runs/demo")
    p.add_argument("--quick", action="store_true", help="a much shorter run (smoke test)")
    p.add_argument("--seed", type=int, default=0, help="training seed of both models (the rooms stay the same)")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("prepare", help="prepare a real dataset")
    prep = p.add_subparsers(dest="dataset", required=True)
    q = prep.add_parser("scannet", help="ScanNetV2 scans + Scan2CAD annotations -> per-scene cache")
    q.add_argument("--scans", required=True, help="folder with scene*/scene*_vh_clean_2.ply")
    q.add_argument("--scan2cad", required=True, help="Scan2CAD full_annotations.json")
    q.add_argument("--out", required=True)
    q.add_argument("--splits", default=None, help="splits folder (default: the shipped metadata)")
    q.set_defaults(func=cmd_prepare)
    q = prep.add_parser("custom", help="your own point clouds + box labels -> checked per-scene cache "
                        "(layout: README 'Your own data', docs/custom_data.md)")
    q.add_argument("--points", required=True, help="folder of <scene>.ply/.pcd/.npy/.npz/.bin/.las/.laz")
    q.add_argument("--labels", required=True, help="folder of <scene>.txt: CLASS CX CY CZ DX DY DZ YAW per line")
    q.add_argument("--out", required=True, help="the prepared folder (data.root of the custom_* configs)")
    q.add_argument("--classes", default=None, help="classes file: NAME [none|2-fold|4-fold|round] per line "
                   "(default: classes.txt beside the labels folder)")
    q.add_argument("--splits", default=None, help="folder with train.txt/val.txt/test.txt (default: beside the "
                   "labels folder; without them every fifth scene is held out for val)")
    q.add_argument("--up-axis", dest="up_axis", choices=("z", "y"), default="z",
                   help="the files' up axis (default z; y-up files are turned to z up)")
    q.add_argument("--units", choices=("m", "cm", "mm"), default="m", help="the files' units (default m)")
    q.add_argument("--features", type=nonnegative_int, default=1,
                   help="feature columns after x,y,z in .bin files (default 1: x y z intensity)")
    q.set_defaults(func=cmd_prepare_custom)

    p = sub.add_parser("example-data", help="write procedural rooms in the layout of your own data (a template)")
    p.add_argument("--out", required=True, help="dataset folder to write (classes.txt, points/, labels/, ...)")
    p.add_argument("--scenes", type=positive_int, default=10)
    p.add_argument("--up-axis", dest="up_axis", choices=("z", "y"), default="z")
    p.add_argument("--units", choices=("m", "cm", "mm"), default="m")
    p.add_argument("--format", nargs="+", default=[".ply"], metavar="EXT",
                   help="cloud file format(s), used in turn: .ply .pcd .npy .npz .bin .las .laz (default .ply)")
    p.set_defaults(func=cmd_example_data)

    p = sub.add_parser("show", help="write a rerun recording of a dataset scene with its boxes")
    p.add_argument("dataset", help="dataset folder or info file, or 'procedural'")
    p.add_argument("--index", type=int, default=0)
    p.add_argument("--out", default="scene.rrd")
    p.set_defaults(func=cmd_show)

    p = sub.add_parser("monitor", help="watch training runs live (zenoh -> rerun)", add_help=False)
    p.add_argument("monitor_args", nargs=argparse.REMAINDER)
    p.set_defaults(func=cmd_monitor)

    p = sub.add_parser("runs", help="one table of training runs: config, status, steps, time, final and best "
                       "mAP, changed settings (--plot: their learning curves)")
    p.add_argument("run_dirs", nargs="+", metavar="DIR", help="run directories (or folders of them), e.g. runs/*")
    p.add_argument("--plot", default=None, metavar="FILE",
                   help="also draw their val/unusual mAP vs step: FILE.rrd (a rerun recording) or FILE.png "
                        "(the viewer's picture; needs Xvfb and a Vulkan driver)")
    p.set_defaults(func=cmd_runs)

    p = sub.add_parser("launch", help="distributed training with torchrun")
    p.add_argument("--nproc", type=positive_int, required=True)
    p.add_argument("--max-restarts", type=nonnegative_int, default=0)
    p.add_argument("--out", default=None)
    p.add_argument("--resume", action="store_true")
    config_args(p)
    p.set_defaults(func=cmd_launch)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    from eon.ops.allocator import reuse_freed_memory

    reuse_freed_memory()  # CPU steps reuse freed memory instead of page-faulting it back in
    if argv[:1] == ["monitor"]:
        # argparse's REMAINDER does not take options first (`eon monitor --listen EP`): hand over
        return cmd_monitor(argparse.Namespace(monitor_args=argv[1:]))
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    # key=value overrides may come after options (`eon train CFG --out D train.epochs=2`)
    unknown = [a for a in extra if a.startswith("-") or "=" not in a or not hasattr(args, "overrides")]
    if unknown:
        parser.error(f"unrecognized arguments: {' '.join(unknown)}")
    if extra:
        args.overrides = list(args.overrides) + extra
    try:
        check_output_paths(args)
        refuse_outputs_over_inputs(args)
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as err:
        # user-fixable input: configs (ConfigError), checkpoints (CheckpointError), files, shapes,
        # NaN points — every library validation error is a ValueError naming the problem
        print(f"eon {args.command}: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # the system refused a read or write (disk full, permissions, ...)
        where = f"{err.filename}: " if err.filename else ""
        print(f"eon {args.command}: error: {where}{err.strerror or err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"eon {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
