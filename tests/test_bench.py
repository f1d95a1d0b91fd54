"""The benchmark scripts' command lines (their timings are measured, not tested: bench/)."""

import subprocess
import sys
from pathlib import Path

import pytest
import torch

BENCH = Path(__file__).resolve().parents[1] / "bench"


@pytest.mark.skipif(torch.cuda.is_available(), reason="the skip is for machines without CUDA")
def test_cuda_throughput_skips_cleanly_without_a_gpu(tmp_path):
    result = subprocess.run(
        [sys.executable, str(BENCH / "train_throughput.py"), "--device", "cuda", "--iterations", "1"],
        cwd=tmp_path, capture_output=True, text=True,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert "no CUDA device on this machine; skipped" in result.stdout and not (tmp_path / "results").exists()


@pytest.mark.parametrize("argument, message", [("--iterations=0", "0: expected an integer of at least 1"),
                                               ("--rounds=0", "0: expected an integer of at least 1"),
                                               ("--task=vmas/nope", "'vmas/nope' is not a BenchMARL task")])
def test_throughput_refuses_bad_settings(tmp_path, argument, message):
    result = subprocess.run([sys.executable, str(BENCH / "train_throughput.py"), argument],
                            cwd=tmp_path, capture_output=True, text=True)
    assert result.returncode == 2 and message in result.stderr
