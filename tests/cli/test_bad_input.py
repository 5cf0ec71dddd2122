"""Bad input and faults: each ends in one line naming the problem (file, key or flag), a non-zero
exit, and nothing overwritten or lost.

Every bad input the suite tries, and where:

| input or fault | what the user gets | test |
|---|---|---|
| `predict --ply/--out/--rrd` naming the input cloud or the checkpoint | refused, both files intact | cli/test_verify.py::test_predict_refuses_to_write_over_its_input_cloud_or_checkpoint |
| `--max-steps 0`, `--rotations -2/0`, `--scenes 0`, `--max-scenes -1` | argparse error naming the flag | cli/test_verify.py::test_counts_below_one_are_refused_naming_the_flag |
| `--tolerance -1`, `--score-threshold nan/2`, `--features -1`, `--max-restarts -1`, `--nproc 0` | argparse error naming the flag | here: test_numbers_out_of_range_are_refused_naming_the_flag |
| `--resume --max-steps N` at step N | trains nothing more | train/test_trainer.py::test_resume_at_max_steps_trains_no_further_step |
| C_4 weights into `model.num_rotations=3` (or 8), another detector | the differing settings named | config/test_config.py::test_weights_of_another_group_order_are_refused_naming_the_setting, test_checkpoint_config_mismatch_is_one_clear_error |
| two trainings in one run directory | refused, naming the holder's pid; stale lock and `.last.pt.*.tmp` removed | train/test_trainer.py::test_a_run_directory_in_use_by_another_training_is_refused |
| CUDA asked for on a CPU-only torch | one line | train/test_trainer.py::test_cuda_on_a_torch_without_cuda_is_one_clear_error |
| `--out` that is a file, a directory where a file is expected, a path under a file, an unwritable folder | refused before any work, naming the flag | here: test_output_paths_are_checked_before_any_work |
| disk full (ENOSPC) while training | the file, the step, and which checkpoint is intact | here: test_disk_full_while_training_says_which_checkpoint_is_intact |
| a system error anywhere else (permissions, I/O) | `eon CMD: error: FILE: reason`, exit 1 | here: test_system_errors_are_one_line |
| random bytes / foreign pickle / truncated `.pt` | why it is unreadable; no weights_only advice | train/test_train_checkpoint.py::test_bad_files_raise_checkpoint_error_naming_the_file |
| truncated `last.pt` on `--resume` | points to the newest intact `epoch_*.pt` | here: test_a_truncated_last_checkpoint_points_to_the_epoch_checkpoint |
| `--resume` with changed model overrides | refused, naming the settings | config/test_config.py::test_resume_with_other_model_settings_is_refused_naming_them |
| an existing run directory without `--resume` | the message names `--resume` | here: test_messages_name_the_flags_not_internal_arguments |
| coordinates of 1e30, NaN points, odd `.bin` sizes, missing files | one line naming the file | data/test_pointcloud_io.py, cli/test_predict.py::test_bad_inputs_exit_2_with_one_line |
| a text file named `.npy` / `.npz`, an empty one, a truncated `.npz` | "not a numpy .npy file" / "damaged or truncated", no pickle advice | here: test_files_that_are_not_numpy_files_are_named |
| a binary file as the config | "not a YAML text file" naming it | here: test_a_binary_config_file_is_named |
| bad config keys, types, values, overrides | key, file or "command-line override" named | config/test_config.py |
| `eon launch` with a bad config | one line before any rank starts | cli/test_verify.py::test_launch_validates_the_config_before_spawning_ranks |
| `prepare` on an empty scans folder, a truncated prepared `.npz`, a broken scene | error / redone / reported and skipped | data/test_real_scan2cad.py::test_prepare_goes_on_past_a_broken_scene_and_restarts |
| telemetry port 99999, malformed endpoints | config error naming the endpoint | telemetry/test_payload.py::test_config_validation |
| malformed telemetry messages | skipped, the monitor goes on | telemetry/test_faults.py |
| malformed KITTI/Scan2CAD/SUN RGB-D files | the file and line named | data/test_real_kitti.py, data/test_real_scan2cad.py, data/test_real_sunrgbd.py |
| KITTI evaluation frames with missing keys, NaN, degenerate boxes | the frame and key named | eval/test_eval_kitti.py::test_bad_input_raises_clear_errors |
| your own labels: unknown class (with a suggestion), wrong number of values, not a number, NaN/inf, size <= 0, binary file | one problem per line, `file:line: ...` | data/test_custom.py::test_every_bad_label_line_is_one_problem_naming_file_and_line |
| `classes.txt`: unknown symmetry word, a class twice, extra words, no classes | `classes.txt:line: ...` | data/test_custom.py::test_classes_file_symmetry_words_and_errors |
| `prepare custom`: empty or NaN cloud, a box with no points inside, a cloud without labels, labels without a cloud, a split naming no scene, a file that is no cloud | one line each naming file (and line), the scene not written, exit 1 | data/test_custom.py::test_prepare_names_every_problem_by_file_and_line_and_writes_only_good_scenes |
| `prepare custom` after a bad edit of a prepared scene, a damaged cache file | the good version kept (and said) / redone | data/test_custom.py::test_prepare_restarts_redo_only_changes_and_keep_a_good_scene_over_a_bad_edit |
| clouds in millimetres prepared as metres | a warning naming the file and `--units mm` | data/test_custom.py::test_millimetres_read_as_metres_are_flagged_and_splits_are_read |
| damaged `.las`/`.laz` | the file named | data/test_custom.py::test_las_and_laz_clouds_round_trip |
| `eval --predictions` with a prediction lacking its score, a prediction without a label file | the file and line named | data/test_custom.py::test_evaluating_label_folders |
| `predict FOLDER --labels` naming the ground-truth labels; a folder with no output flag; `eval` with half of its arguments; `data.custom.units` other than prepared; an unprepared `data.root` | refused before any work, one line, nothing overwritten | cli/test_custom_data.py::test_model_eval_and_bad_inputs_on_the_loop |
| `prepare custom --out`, `predict --labels`, `predict FOLDER --out`, `example-data --out` naming a file | refused naming the flag | here: test_output_paths_are_checked_before_any_work |
| a PLY body shorter than its header (binary, ascii); a header declaring 100M vertices over 30k | "truncated PLY: header says N vertices ..." before allocating | data/test_pointcloud_io.py::test_a_ply_shorter_than_its_header_is_refused, test_a_ply_declaring_a_huge_count_is_refused_before_allocating |
| PLY properties in another order; `diffuse_*`, 16-bit or float colours | read by name, exactly | data/test_pointcloud_io.py::test_ply_vertex_properties_are_read_by_name, test_ply_colours_may_be_diffuse_16_bit_or_float |
| a double-precision PCD; PCD headers that lie (more points than the body, bad SIZE/TYPE/DATA) | read exactly / "truncated PCD ..." or the header problem named | data/test_pointcloud_io.py::test_a_double_precision_pcd_is_not_read_as_zeros, test_bad_pcd_headers_are_named |
| a transposed `.npy` [3, N]; a cloud of one repeated point; complex or pickled arrays | "looks transposed ... save arr.T" / "all N points are the same point" / what the array holds | data/test_pointcloud_io.py::test_a_transposed_array_is_refused, test_a_cloud_of_identical_points_is_refused, test_complex_and_object_arrays_are_refused_by_what_they_hold |
| a UTF-8 BOM in classes.txt, a label or a split file | not part of line 1 | data/test_custom.py::test_a_byte_order_mark_is_not_part_of_the_first_line |
| `predict --labels` over a prediction file edited by hand | refused naming the file, the edit kept | cli/test_custom_data.py::test_model_eval_and_bad_inputs_on_the_loop |
| `prepare custom` killed half way with another classes.txt; two prepares into one `--out` | no dataset.json until it finishes / the second refused naming the pid | data/test_custom.py::test_a_prepare_killed_half_way_leaves_no_dataset_to_train_on, test_two_prepares_into_one_folder_are_refused |
| a dangling or looping symlink, a non-UTF-8 file name in points/; a scene in train and val; yaw in degrees; a split line naming a scene with spaces; a mm cloud under metre labels | one problem or warning line each, the other scenes prepared | data/test_custom.py::test_links_file_names_splits_and_yaws_that_would_mislead_are_named, test_split_files_say_why_a_scene_name_with_spaces_cannot_be_listed, test_millimetre_clouds_with_metre_labels_are_one_line_with_the_units_hint |
| `1e-4`, `010`, `yes` in a config; duplicate sections; 5000 nested brackets; a 5000-level key; `model=`; a missing or 40-deep `base:`; `data.num_points=1e10` | YAML 1.2 values / one short line naming file, line and column or the override | config/test_config.py::test_scalars_are_read_as_yaml_1_2, test_bad_yaml_is_one_line_naming_the_file_and_line, test_hostile_overrides_are_one_short_error, test_a_base_chain_names_the_file_whose_base_is_missing_and_stops_when_too_deep |
| a KITTI DontCare detection with -1 sizes | skipped, as the devkit does | eval/test_eval_kitti.py::test_dontcare_detections_with_placeholder_sizes_are_skipped_as_the_devkit_does |
| KITTI AP at the devkit's loose overlaps (Car 0.5, Pedestrian/Cyclist 0.25) | `bev_loose` / `3d_loose` beside the strict ones, a table in `eon eval` | eval/test_eval_kitti.py::test_the_loose_overlap_set_counts_a_box_that_misses_the_strict_one |
| a `.bin` to an indoor model without `--features`; `eon predict -room.ply` | "give --features F" / "write ./-room.ply" | cli/test_predict.py::test_bad_inputs_exit_2_with_one_line, here: test_a_file_name_starting_with_a_dash_gets_the_dot_slash_hint |
| 8-bit RGB (0-255) in a custom cloud | a warning at prepare; a colour model's training refuses it as predict does | data/test_custom.py::test_8_bit_colours_are_flagged_at_prepare_and_refused_by_colour_training_as_by_predict |
| a flood of telemetry; a 2 MB metrics message | every lost message counted; refused unread | telemetry/test_faults.py::test_a_flood_is_counted_as_dropped_and_an_oversized_payload_is_refused_unread |
| `train.loggers=[mlfow]`; a tracker that is not installed (`train.loggers=[wandb]` without wandb) | a config error listing csv, tensorboard, mlflow, wandb; one line naming `pip install 'eon[tracking]'`, before any step | train/test_tracking.py::test_unknown_logger_names_are_a_config_error_listing_the_known_ones, test_eon_train_with_a_tracker_not_installed_is_one_line |
| a tracker failing while training (disk full, server gone) | one warning, training goes on without it | train/test_tracking.py::test_a_failing_tracker_warns_once_and_training_goes_on |
| `eon runs` on paths that are not run directories; `--plot x.txt`; `--plot x.png` without Xvfb | named and left out (none at all: one line); one line; one line naming `--plot x.rrd` | cli/test_runs.py::test_a_folder_of_runs_stands_for_them_and_other_paths_are_named, test_plot_refuses_other_files_and_a_picture_it_cannot_draw |
"""

import errno
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from eon.cli import main

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "train"))
import train_dummy as dummy  # noqa: E402


def one_error_line(capsys, command: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"eon {command}: error: "), err
    return err[0]


@pytest.mark.parametrize("argv,flag,problem", [
    (["eval", "procedural_votenet", "--checkpoint", "x.pt", "--out", "{dir}"], "--out", "is a directory"),
    (["predict", "cloud.npy", "--checkpoint", "x.pt", "--out", "{dir}"], "--out", "is a directory"),
    (["predict", "cloud.npy", "--checkpoint", "x.pt", "--rrd", "{file}/x.rrd"], "--rrd", "is a file, not a directory"),
    (["predict", "cloud.npy", "--checkpoint", "x.pt", "--label-2", "{file}"], "--label-2", "is a file; give a directory"),
    (["train", "procedural_votenet", "--out", "{file}"], "--out", "is a file; give a directory"),
    (["train", "procedural_votenet", "--out", "{file}/run"], "--out", "is a file, not a directory"),
    (["show", "procedural", "--out", "{dir}"], "--out", "is a directory"),
    (["demo", "--out", "{locked}/demo"], "--out", "is not writable"),
    (["prepare", "custom", "--points", "p", "--labels", "l", "--out", "{file}"], "--out", "is a file; give a directory"),
    (["predict", "cloud.npy", "--checkpoint", "x.pt", "--labels", "{file}"], "--labels", "is a file; give a directory"),
    (["predict", "{dir}", "--checkpoint", "x.pt", "--out", "{file}"], "--out", "is a file; give a directory"),
    (["example-data", "--out", "{file}/data"], "--out", "is a file, not a directory"),
])
def test_output_paths_are_checked_before_any_work(tmp_path, argv, flag, problem, capsys):
    folder, file, locked = tmp_path / "folder", tmp_path / "file", tmp_path / "locked"
    folder.mkdir()
    file.write_text("keep me")
    locked.mkdir(mode=0o555)
    if problem == "is not writable" and __import__("os").access(locked, __import__("os").W_OK):
        pytest.skip("running as a user who can write anywhere (root)")
    argv = [a.format(dir=folder, file=file, locked=locked) for a in argv]
    assert main(argv) == 2
    line = one_error_line(capsys, argv[0])
    assert f"{flag} " in line and problem in line
    assert file.read_text() == "keep me" and list(folder.iterdir()) == []


@pytest.mark.parametrize("argv,flag", [
    (["verify", "procedural_eon_votenet", "--tolerance", "-1"], "--tolerance"),
    (["predict", "c.npy", "--checkpoint", "x.pt", "--score-threshold", "nan"], "--score-threshold"),
    (["predict", "c.npy", "--checkpoint", "x.pt", "--score-threshold", "2"], "--score-threshold"),
    (["predict", "c.npy", "--checkpoint", "x.pt", "--features", "-1"], "--features"),
    (["launch", "procedural_votenet", "--nproc", "2", "--max-restarts", "-1"], "--max-restarts"),
    (["launch", "procedural_votenet", "--nproc", "0"], "--nproc"),
])
def test_numbers_out_of_range_are_refused_naming_the_flag(argv, flag, capsys):
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 2
    assert f"argument {flag}: must be" in capsys.readouterr().err


def make_trainer(run_dir, **config):
    from eon.train import Trainer

    torch.manual_seed(0)
    return Trainer(dummy.make_model(), dummy.TinyLoss(), dummy.TinyScenes(10), dummy.collate,
                   dummy.tiny_config(**config), run_dir)


def test_disk_full_while_training_says_which_checkpoint_is_intact(tmp_path, monkeypatch):
    import eon.train.checkpoint as checkpoint

    real_save, calls = torch.save, []

    def save_then_disk_full(obj, f, *args, **kwargs):
        calls.append(1)
        if len(calls) >= 3:  # steps 1 and 2 are saved, the disk fills up at step 3
            f.write(b"partial")
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_save(obj, f, *args, **kwargs)

    monkeypatch.setattr(checkpoint.torch, "save", save_then_disk_full)
    with pytest.raises(OSError) as err:
        make_trainer(tmp_path, checkpoint_every=1).fit()
    message = str(err.value)
    assert err.value.errno == errno.ENOSPC
    assert "No space left on device (training stopped at step 3)" in message
    assert f"the last checkpoint {tmp_path / 'checkpoints' / 'last.pt'} (step 2) is intact" in message
    assert "--resume" in message
    monkeypatch.setattr(checkpoint.torch, "save", real_save)
    assert checkpoint.load_checkpoint(tmp_path / "checkpoints" / "last.pt")["step"] == 2
    assert not list((tmp_path / "checkpoints").glob(".*.tmp"))  # no half-written file left behind
    assert not (tmp_path / ".train.lock").exists()
    assert make_trainer(tmp_path, checkpoint_every=1).fit(resume="auto")["step"] == 9  # the run goes on


def test_system_errors_are_one_line(monkeypatch, capsys):
    import eon.pipeline

    def disk_full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device (training stopped at step 7); ...", "runs/x/metrics.jsonl")

    monkeypatch.setattr(eon.pipeline, "train", disk_full)
    assert main(["train", "procedural_votenet", "--out", "runs/never-created"]) == 1
    line = one_error_line(capsys, "train")
    assert line == "eon train: error: runs/x/metrics.jsonl: No space left on device (training stopped at step 7); ..."


def test_a_truncated_last_checkpoint_points_to_the_epoch_checkpoint(tmp_path):
    from eon.train.checkpoint import CheckpointError

    make_trainer(tmp_path, epochs=2).fit()
    last = tmp_path / "checkpoints" / "last.pt"
    last.write_bytes(last.read_bytes()[:1000])  # an interrupted copy
    with pytest.raises(CheckpointError, match="last.pt: is truncated") as err:
        make_trainer(tmp_path, epochs=3).fit(resume="auto")
    assert f"the newest epoch checkpoint {tmp_path / 'checkpoints' / 'epoch_0001.pt'} is kept apart" in str(err.value)


def test_messages_name_the_flags_not_internal_arguments(tmp_path):
    make_trainer(tmp_path, epochs=1).fit()
    with pytest.raises(ValueError, match="already holds a checkpoint .* continue it with --resume"):
        make_trainer(tmp_path, epochs=1).fit()


def test_files_that_are_not_numpy_files_are_named(tmp_path):
    from eon.data.io.pointcloud import read_point_cloud
    from eon.data.readers.scan2cad import read_cache

    text = tmp_path / "cloud.npy"
    text.write_text("x y z\n1 2 3\n")
    with pytest.raises(ValueError, match=r"cloud.npy: not a numpy .npy file \(no .npy header; it holds text") as err:
        read_point_cloud(text)
    assert "pickle" not in str(err.value)
    (tmp_path / "empty.npy").write_bytes(b"")
    with pytest.raises(ValueError, match=r"empty.npy: not a numpy .npy file .* nothing \(empty file\)"):
        read_point_cloud(tmp_path / "empty.npy")
    scene = tmp_path / "scene0000_00.npz"
    np.savez(scene, points=np.zeros((4, 3)))
    scene.write_bytes(scene.read_bytes()[:40])  # truncated: the zip directory is gone
    with pytest.raises(ValueError, match="scene0000_00.npz: damaged or truncated .npz file"):
        read_cache(scene)
    scene.write_text("not an archive")
    with pytest.raises(ValueError, match="scene0000_00.npz: not a numpy .npz file"):
        read_cache(scene)


def test_a_binary_config_file_is_named(tmp_path, capsys):
    config = tmp_path / "model.yaml"
    config.write_bytes(b"model:\n  \x96\xff\x00 binary")
    assert main(["train", str(config), "--out", str(tmp_path / "run")]) == 2
    line = one_error_line(capsys, "train")
    assert "model.yaml: not a YAML text file (byte 9 is 0x96, not UTF-8)" in line


def test_a_training_stopped_by_a_signal_exits_non_zero(tmp_path, monkeypatch, capsys):
    # issue 28 item 17: with SIGINT ignored by the parent, the trainer stops at the signal but the
    # re-raised signal does nothing; `eon train` printed "trained 6 steps" and exited 0
    import signal

    import eon.pipeline
    from eon.cli import main

    monkeypatch.setattr(eon.pipeline, "train", lambda *a, **k: {"step": 6, "stopped_by_signal": int(signal.SIGINT)})
    code = main(["train", "procedural_votenet", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert code == 128 + signal.SIGINT
    assert "stopped by signal SIGINT after 6 steps" in err and "--resume" in err
    monkeypatch.setattr(eon.pipeline, "train", lambda *a, **k: {"step": 12, "stopped_by_signal": None})
    assert main(["train", "procedural_votenet", "--out", str(tmp_path / "run")]) == 0


def test_no_output_may_destroy_an_input(tmp_path, capsys):
    # issue 28 items 7-10, one check for every command: the same file, a folder containing an
    # input, or an existing file inside an input folder is refused before any work
    from eon.cli import main

    checkpoint = tmp_path / "model.pt"
    checkpoint.write_bytes(b"weights")
    labels, predictions = tmp_path / "labels", tmp_path / "predictions"
    for folder in (labels, predictions):
        folder.mkdir()
        (folder / "room_000.txt").write_text("chair 0 0 0 1 1 1 0\n")
    clouds = tmp_path / "clouds"
    clouds.mkdir()
    (clouds / "room_000.ply").write_bytes(b"ply")
    link = tmp_path / "link.pt"
    link.symlink_to(checkpoint)
    cases = [
        (["eval", "procedural_votenet", "--checkpoint", str(checkpoint), "--out", str(link)], "is the --checkpoint file"),
        (["eval", "--predictions", str(predictions), "--labels", str(labels), "--out", str(labels / "room_000.txt")],
         "is a file inside the --labels folder"),
        (["predict", str(clouds), "--checkpoint", str(checkpoint), "--labels", str(tmp_path)], "contains the input folder"),
        (["predict", str(clouds), "--checkpoint", str(checkpoint), "--ply", str(clouds)], "is the input folder"),
        (["prepare", "custom", "--points", str(clouds), "--labels", str(labels), "--out", str(clouds)],
         "is the --points folder"),
        (["prepare", "custom", "--points", str(clouds), "--labels", str(labels), "--out", str(tmp_path)],
         "contains the --points folder"),
        (["example-data", "--out", str(labels)], "is not empty"),
    ]
    for argv, message in cases:
        assert main(argv) == 2, argv
        assert message in capsys.readouterr().err, (argv, message)
    assert checkpoint.read_bytes() == b"weights" and (clouds / "room_000.ply").read_bytes() == b"ply"
    assert (labels / "room_000.txt").read_text() == "chair 0 0 0 1 1 1 0\n"


def test_a_file_name_starting_with_a_dash_gets_the_dot_slash_hint(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    Path("-room.ply").write_bytes(b"ply\n")
    with pytest.raises(SystemExit) as exit_:
        main(["predict", "-room.ply", "--checkpoint", "x.pt"])
    assert exit_.value.code == 2
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert line.startswith("eon predict: error: ") and line.endswith(
        "('-room.ply' starts with '-', so it was read as an option: write ./-room.ply)")
