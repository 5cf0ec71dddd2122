"""`eon verify` exactly as the README shows it: the shipped procedural configs at random init, on
the default probe scenes (no --checkpoint, no overrides)."""

import pytest

from eon.cli import main


# every shipped equivariant config of the CPU-sized families (the full-size scan2cad/sunrgbd/kitti
# ones share these modules at 10x the points)
EON_CONFIGS = [
    "procedural_eon_votenet", "procedural_pre_eon_votenet", "procedural_full_eon_votenet",
    "procedural_eon_votenet_n2", "procedural_eon_votenet_n6", "procedural_eon_votenet_n8",
    "procedural_eon_votenet_objaug", "procedural_eon_votenet_oracle_both", "procedural_eon_votenet_pointnet2",
    "street_eon_pointrcnn", "procedural_eon_group_free",
]


@pytest.mark.slow
@pytest.mark.parametrize("config", EON_CONFIGS)
def test_verify_passes_for_the_shipped_eon_configs(config, capsys):
    assert main(["verify", config, "--turn-angles", "0", "45"]) == 0  # the default's 13 angles: minutes
    out = capsys.readouterr().out
    assert "PASS" in out and "objects turned in place" in out and "\n     45 " in out


def test_verify_without_turn_angles_checks_the_scene_level_contract_only(capsys):
    assert main(["verify", "procedural_eon_votenet", "--turn-angles"]) == 0  # none: the scene-level contract only
    out = capsys.readouterr().out
    assert "PASS" in out and "objects turned in place" not in out


@pytest.mark.parametrize("config", ["procedural_votenet", "procedural_group_free"])
def test_verify_fails_for_the_shipped_plain_configs(config, capsys):
    assert main(["verify", config]) == 1
    assert "FAIL" in capsys.readouterr().out


@pytest.mark.parametrize("argv,flag", [
    (["verify", "procedural_eon_votenet", "--rotations", "-2"], "--rotations"),
    (["verify", "procedural_eon_votenet", "--rotations", "0"], "--rotations"),
    (["verify", "procedural_eon_votenet", "--scenes", "0"], "--scenes"),
    (["train", "procedural_votenet", "--max-steps", "0"], "--max-steps"),
    (["eval", "procedural_votenet", "--checkpoint", "x.pt", "--max-scenes", "-1"], "--max-scenes"),
])
def test_counts_below_one_are_refused_naming_the_flag(argv, flag, capsys):
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {flag}: must be a positive integer" in err


@pytest.mark.parametrize("flag", ["--ply", "--out", "--rrd"])
def test_predict_refuses_to_write_over_its_input_cloud_or_checkpoint(tmp_path, flag, capsys):
    cloud, checkpoint = tmp_path / "cloud.ply", tmp_path / "model.pt"
    cloud.write_bytes(b"ply data that must survive")
    checkpoint.write_bytes(b"weights that must survive")
    assert main(["predict", str(cloud), "--checkpoint", str(checkpoint), flag, str(cloud)]) == 2
    assert "is the input cloud: refusing to overwrite it" in capsys.readouterr().err
    assert main(["predict", str(cloud), "--checkpoint", str(checkpoint), flag, str(checkpoint)]) == 2
    assert "is the --checkpoint file" in capsys.readouterr().err
    assert cloud.read_bytes() == b"ply data that must survive"
    assert checkpoint.read_bytes() == b"weights that must survive"


def test_launch_validates_the_config_before_spawning_ranks(monkeypatch, capsys):
    import eon.train.distributed as distributed

    spawned = []
    monkeypatch.setattr(distributed, "launch", lambda *a, **k: spawned.append(a) or 0)
    assert main(["launch", "--nproc", "2", "procedural_votenet", "model.num_proposalz=3"]) == 2
    assert "model.num_proposalz" in capsys.readouterr().err and not spawned
    with pytest.raises(SystemExit) as stop:
        main(["launch", "--nproc", "0", "procedural_votenet"])
    assert stop.value.code == 2 and not spawned
