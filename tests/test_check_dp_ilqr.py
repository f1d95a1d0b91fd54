"""`python eval/check_dp_ilqr.py`: the pieces that run without the public dpilqr package."""

import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "eval" / "check_dp_ilqr.py"


@pytest.fixture(scope="module")
def script():
    spec = importlib.util.spec_from_file_location("check_dp_ilqr", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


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
