"""Config files: validation errors name the key and the file; overrides; base inheritance."""

import subprocess
import sys

import pytest

from eon.config import ConfigError
from eon.experiment import load_experiment, shipped_configs
from eon.pipeline import load_detector


@pytest.mark.parametrize("path", shipped_configs(), ids=lambda p: p.stem)
def test_every_shipped_config_loads(path):
    config = load_experiment(path)
    assert config.name == path.stem


def test_unknown_key_names_key_file_and_suggestion(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("base: procedural_eon_votenet\nmodel:\n  num_rotation: 4\n")
    with pytest.raises(ConfigError) as err:
        load_experiment(bad)
    message = str(err.value)
    assert str(bad) in message and "'model.num_rotation'" in message and "model.num_rotations" in message


def test_wrong_type_and_bad_value(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("base: procedural_eon_votenet\ntrain:\n  epochs: many\n")
    with pytest.raises(ConfigError, match=r"'train.epochs' must be int"):
        load_experiment(bad)
    with pytest.raises(ConfigError, match="model.detector.*one of"):
        load_experiment("procedural_eon_votenet", ["model.detector=votenett"])
    with pytest.raises(ConfigError, match="plain backbone"):
        load_experiment("procedural_eon_votenet", ["model.detector=votenet"])
    with pytest.raises(ConfigError, match="input_features"):
        load_experiment("procedural_eon_votenet", ["model.input_features=4"])
    # multi-scale grouping: one nsample and one MLP per radius, named by layer
    with pytest.raises(ConfigError, match="SA layer 1: multi-scale grouping needs one MLP"):
        load_experiment("street_eon_pointrcnn", ["model.pointnet2.sa_channels=[[16,32],[[32],[64]],[[64],[64]],[[64],[128]]]"])
    with pytest.raises(ConfigError, match="SA layer 2: multi-scale grouping needs one nsample"):
        load_experiment("street_eon_pointrcnn", ["model.pointnet2.nsamples=[[8,16],[8],[8,16],[8,8]]"])


def test_overrides_and_base_merge():
    config = load_experiment("procedural_votenet", ["train.epochs=3", "model.kpconv.fp_channels=16"])
    assert config.train.epochs == 3
    assert config.model.detector == "votenet" and config.model.num_rotations == 1
    assert config.model.kpconv.fp_channels == 16
    assert config.data.num_points == load_experiment("procedural_eon_votenet").data.num_points
    with pytest.raises(ConfigError, match="key=value"):
        load_experiment("procedural_votenet", ["train.epochs"])


def test_missing_config_and_base_loop(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_experiment(tmp_path / "nope.yaml")
    loop = tmp_path / "a.yaml"
    loop.write_text("base: a.yaml\n")
    with pytest.raises(ConfigError, match="loops"):
        load_experiment(loop)


def test_checkpoint_config_mismatch_is_one_clear_error(tmp_path):
    import torch

    from eon.train.checkpoint import FORMAT, CheckpointError, save_checkpoint
    from tests.detectors.tiny import TINY_OVERRIDES

    eon = load_experiment("procedural_eon_votenet", TINY_OVERRIDES)
    detector = load_detector(eon, None)
    path = save_checkpoint(tmp_path / "eon.pt", {"format": FORMAT, "step": 0, "epoch": 0, "batch_in_epoch": 0,
                                                  "model": detector.state_dict(), "optimizer": {}})
    plain = load_experiment("procedural_votenet", TINY_OVERRIDES)
    with pytest.raises(CheckpointError, match="does not match config 'procedural_votenet'"):
        load_detector(plain, path)
    assert torch.load(path, weights_only=True)["step"] == 0


@pytest.mark.parametrize("rotations", [3, 8])
def test_weights_of_another_group_order_are_refused_naming_the_setting(tmp_path, rotations):
    from eon.experiment import config_dict
    from eon.train.checkpoint import FORMAT, CheckpointError, save_checkpoint
    from tests.detectors.tiny import TINY_OVERRIDES

    c4 = load_experiment("procedural_eon_votenet", TINY_OVERRIDES)
    path = save_checkpoint(tmp_path / "c4.pt", {"format": FORMAT, "step": 0, "epoch": 0, "batch_in_epoch": 0,
                                                 "model": load_detector(c4, None).state_dict(), "optimizer": {},
                                                 "config": config_dict(c4)})
    other = load_experiment("procedural_eon_votenet", [*TINY_OVERRIDES, f"model.num_rotations={rotations}"])
    with pytest.raises(CheckpointError, match=f"model.num_rotations is 4 in the checkpoint, {rotations} asked"):
        load_detector(other, path)


def test_cli_reports_bad_config_in_one_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("base: procedural_eon_votenet\ndata: {num_pointz: 3}\n")
    result = subprocess.run([sys.executable, "-m", "eon.cli", "verify", str(bad)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "data.num_pointz" in lines[0] and str(bad) in lines[0]


def test_resume_with_other_model_settings_is_refused_naming_them(tmp_path):
    from eon.pipeline import train
    from eon.train.checkpoint import CheckpointError
    from tests.detectors.tiny import TINY_OVERRIDES

    small = [*TINY_OVERRIDES, "data.procedural.num_val_scenes=1", "eval.every_epochs=0"]
    config = load_experiment("procedural_votenet", small)
    train(config, tmp_path, max_steps=1)
    before = (tmp_path / "config.yaml").read_text()
    other = load_experiment("procedural_votenet", [*small, "model.num_proposals=8"])
    with pytest.raises(CheckpointError, match="model.num_proposals is 16 in the checkpoint, 8 asked"):
        train(other, tmp_path, resume="auto", max_steps=2)
    assert (tmp_path / "config.yaml").read_text() == before


def test_kpconv_impl_is_no_model_difference_for_checkpoints():
    import copy

    from eon.experiment import config_dict
    from eon.train.checkpoint import model_differences

    dense = config_dict(load_experiment("procedural_eon_votenet"))
    sparse = config_dict(load_experiment("procedural_eon_votenet", ["model.kpconv.impl=sparse"]))
    assert sparse["model"]["kpconv"]["impl"] == "sparse" and model_differences(dense, sparse) == []
    older = copy.deepcopy(dense)
    del older["model"]["kpconv"]["impl"]  # a checkpoint written before the setting existed
    assert model_differences(older, sparse) == []
    narrower = config_dict(load_experiment("procedural_eon_votenet", ["model.kpconv.fp_channels=16"]))
    assert [d.split(" is ")[0] for d in model_differences(dense, narrower)] == ["model.kpconv"]


def test_a_bad_override_is_named_as_the_command_line_not_the_yaml_file():
    with pytest.raises(ConfigError, match=r"command-line override \(model.num_proposalz=3\) on procedural_votenet.yaml"):
        load_experiment("procedural_votenet", ["model.num_proposalz=3"])
    with pytest.raises(ConfigError, match="command-line override"):
        load_experiment("procedural_votenet", ["train.lr=-1"])


def test_yaml_aliases_are_refused_before_they_expand(tmp_path):
    # a "billion laughs" config: 9 levels of 10 aliases (issue 28 item 15: it hung eon eval)
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    for i in range(1, 9):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]")
    lines.append("description: *a8")
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text("base: procedural_eon_votenet\n" + "\n".join(lines) + "\n")
    with pytest.raises(ConfigError, match=r"bomb.yaml.*aliases \(\*a0\) are not allowed") as err:
        load_experiment(bomb)
    assert len(str(err.value)) < 1000
    with pytest.raises(ConfigError, match="aliases"):
        load_experiment("procedural_eon_votenet", ["description=*a"])


def test_a_byte_order_mark_is_not_part_of_the_config(tmp_path):
    config = tmp_path / "bom.yaml"
    config.write_bytes("\ufeff# a comment first\nbase: procedural_eon_votenet\ntrain: {epochs: 3}\n".encode())
    assert load_experiment(config).train.epochs == 3


def test_a_huge_bad_value_is_quoted_short(tmp_path):
    bad = tmp_path / "long.yaml"
    bad.write_text("base: procedural_eon_votenet\ntrain:\n  epochs: " + "x" * 100000 + "\n")
    with pytest.raises(ConfigError, match=r"'train.epochs' must be int, got 'xxx.*\.\.\. \(100002 characters\)") as err:
        load_experiment(bad)
    assert len(str(err.value)) < 500


def test_scalars_are_read_as_yaml_1_2():
    # YAML 1.1 refused 1e-4 as a float, read 010 as octal 8 and yes as true (issue 28)
    assert load_experiment("procedural_votenet", ["train.lr=1e-4"]).train.lr == 1e-4
    assert load_experiment("procedural_votenet", ["train.epochs=010"]).train.epochs == 10
    with pytest.raises(ConfigError, match=r"'train.amp' must be bool, got 'yes'"):
        load_experiment("procedural_votenet", ["train.amp=yes"])
    assert load_experiment("procedural_votenet", ["train.amp=false"]).train.amp is False


@pytest.mark.parametrize("text, problem", [
    ("train: {lr: 0.1}\ntrain: {epochs: 2}\n", r"key 'train' appears twice \(first on line 2\); merge the two into one at line 3"),
    ("description: " + "[" * 5000 + "]" * 5000 + "\n", r"nested more than 32 levels deep at line 2"),
    ("train:\n  lr: [1, 2\n", r"not valid YAML: expected ',' or '\]', but got .* at line 4, column 1$"),
])
def test_bad_yaml_is_one_line_naming_the_file_and_line(tmp_path, text, problem):
    config = tmp_path / "bad.yaml"
    config.write_text("base: procedural_votenet\n" + text)
    with pytest.raises(ConfigError, match=problem) as err:
        load_experiment(config)
    assert str(err.value).startswith(f"{config}: ") and "\n" not in str(err.value)


@pytest.mark.parametrize("override, problem", [
    ("model=", r"override 'model=': 'model' is a section, not a value; set its keys \(model.NAME=VALUE\)"),
    ("a." * 5000 + "b=1", r"a key of 5001 levels \(configs have at most 32\)"),
    ("[" * 20000, r"override '\[\[\[.*\.\.\. \(20002 characters\) is not of the form key=value"),
    ("description=" + "[" * 20000 + "]" * 20000, r"nested more than 32 levels deep"),
    ("data.num_points=10000000000", r"num_points must be <= 4,194,304"),
    ("data.ground_share=1.5", r"ground_share must be a fraction in \[0, 1\] or null, got 1.5"),
    ("data.ground_share=true", r"'data.ground_share' must be float or null, got True"),
])
def test_hostile_overrides_are_one_short_error(override, problem):
    with pytest.raises(ConfigError, match=problem) as err:
        load_experiment("procedural_votenet", [override])
    assert len(str(err.value)) < 400


def test_a_base_chain_names_the_file_whose_base_is_missing_and_stops_when_too_deep(tmp_path):
    (tmp_path / "child.yaml").write_text("base: no_such_config\n")
    with pytest.raises(ConfigError, match=rf"{tmp_path / 'child.yaml'}: base 'no_such_config' not found"):
        load_experiment(tmp_path / "child.yaml")
    for i in range(40):  # a 40-file chain (1500 files was a RecursionError)
        (tmp_path / f"c{i}.yaml").write_text(f"base: c{i + 1}.yaml\n" if i < 39 else "base: procedural_votenet\n")
    with pytest.raises(ConfigError, match=r"'base' chain more than 32 files deep"):
        load_experiment(tmp_path / "c0.yaml")
