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
    "street_eon_pointrcnn",
]


@pytest.mark.parametrize("config", EON_CONFIGS)
def test_verify_passes_for_the_shipped_eon_configs(config, capsys):
    assert main(["verify", config]) == 0
    assert "PASS" in capsys.readouterr().out


def test_verify_fails_for_the_shipped_votenet_config(capsys):
    assert main(["verify", "procedural_votenet"]) == 1
    assert "FAIL" in capsys.readouterr().out
