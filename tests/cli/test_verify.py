"""`eon verify` exactly as the README shows it: the shipped procedural configs at random init, on
the default probe scenes (no --checkpoint, no overrides)."""

import pytest

from eon.cli import main


@pytest.mark.parametrize("config", ["procedural_eon_votenet", "procedural_pre_eon_votenet"])
def test_verify_passes_for_the_shipped_eon_configs(config, capsys):
    assert main(["verify", config]) == 0
    assert "PASS" in capsys.readouterr().out


def test_verify_fails_for_the_shipped_votenet_config(capsys):
    assert main(["verify", "procedural_votenet"]) == 1
    assert "FAIL" in capsys.readouterr().out
