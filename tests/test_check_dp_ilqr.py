"""`python eval/check_dp_ilqr.py`: the pieces that run without the public dpilqr package."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch

from benchmarl_gaingain.baselines.dp_ilqr import unicycle_step

SCRIPT = Path(__file__).resolve().parents[1] / "eval" / "check_dp_ilqr.py"


@pytest.fixture(scope="module")
def script():
    spec = importlib.util.spec_from_file_location("check_dp_ilqr", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_euler_jacobians_are_those_of_the_unicycle_step(script):
    generator = torch.Generator().manual_seed(0)
    for _ in range(5):
        x = torch.randn(4, generator=generator, dtype=torch.float64)
        u = torch.randn(2, generator=generator, dtype=torch.float64)
        A, B = torch.autograd.functional.jacobian(lambda x, u: unicycle_step(x, u, 0.05), (x, u))
        A_script, B_script = script.euler_unicycle_jacobians(x.numpy(), 0.05)
        np.testing.assert_allclose(A_script, A.numpy(), rtol=0, atol=1e-15)
        np.testing.assert_allclose(B_script, B.numpy(), rtol=0, atol=1e-15)


def test_missing_dpilqr_named_with_the_way_to_install_it(script, monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(script, "dpilqr", None)
    with pytest.raises(SystemExit):
        script.main(["--out", str(tmp_path / "check.json")])
    assert "dpilqr" in capsys.readouterr().err
    assert not (tmp_path / "check.json").exists()


def test_bad_instance_index_refused(script, monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(script, "dpilqr", object())  # past the import check, refused before any solve
    with pytest.raises(SystemExit):
        script.main(["--instances", "-1", "--out", str(tmp_path / "check.json")])
    assert "--instances" in capsys.readouterr().err
