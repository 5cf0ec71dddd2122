"""bench/gpu_check.py runs end to end (on the CPU, tiny): train, evaluate, verify, time inference."""

from bench.gpu_check import main
from tests.detectors.tiny import TINY_OVERRIDES


def test_gpu_check_runs_its_three_parts_and_writes_the_report(tmp_path, capsys):
    code = main(["--device", "cpu", "--steps", "2", "--eval-scenes", "2", "--runs", "1", "--points", "4096",
                 "--groups", "0", "--verify", "procedural_eon_votenet", "--out", str(tmp_path),
                 "--overrides", *TINY_OVERRIDES, "train.batch_size=2"])
    report = (tmp_path / "gpu_check.md").read_text()
    assert code == 0, report
    assert "procedural_eon_votenet, 2 steps on cpu" in report and "val mAP@0.25" in report
    assert "| procedural_eon_votenet |" in report and "| exact |" in report
    rows = [line for line in report.splitlines() if line.startswith("| EON-VoteNet (scan2cad_eon_votenet) | 4096 |")]
    assert len(rows) == 1 and rows[0].split(" | ")[3]  # timed, with its EON / plain ratio


def test_gpu_check_without_cuda_says_so(capsys):
    import pytest
    import torch

    if torch.cuda.is_available():
        pytest.skip("a CUDA device is here")
    assert main(["--device", "cuda"]) == 2
    assert "no CUDA device here" in capsys.readouterr().err
