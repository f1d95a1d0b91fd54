"""The LQR sweep's variants are settings the experiment knows, and its CLI refuses bad input."""

import dataclasses

import pytest

from benchmarl_gaingain.experiments import lqr, lqr_sweep


@pytest.mark.parametrize("name", sorted(lqr_sweep.VARIANTS))
def test_every_variant_changes_existing_settings(name):
    base = lqr.SETTINGS["full"]
    changes = lqr_sweep.VARIANTS[name]
    fields = {field.name for field in dataclasses.fields(lqr.Settings)}
    assert set(changes) <= fields, f"{name} sets unknown fields {set(changes) - fields}"
    settings = dataclasses.replace(base, **changes)
    for key, value in changes.items():
        assert getattr(settings, key) == value


def test_unknown_variant_refused(capsys):
    with pytest.raises(SystemExit):
        lqr_sweep.main(["--variants", "no_such_variant"])
    assert "no_such_variant" in capsys.readouterr().err
