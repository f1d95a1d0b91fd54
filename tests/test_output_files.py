"""Output folders claimed before writing, atomic writes, strict JSON (output_files.py)."""

import json
import math
import os

import numpy as np
import pytest

from benchmarl_gaingain.output_files import atomic_path, atomic_paths, claim_output_dir, OutputExistsError, write_json


def test_a_folder_with_results_is_refused_without_overwrite(tmp_path):
    folder = claim_output_dir(tmp_path / "run", overwrite=False, names=["summary.json"])
    (folder / "summary.json").write_text("{}")
    claim_output_dir(folder, overwrite=False, names=["other.csv"])  # writing other files is fine
    with pytest.raises(OutputExistsError, match=r"run already holds summary.json; pass --overwrite"):
        claim_output_dir(folder, overwrite=False, names=["summary.json", "other.csv"])
    claim_output_dir(folder, overwrite=True, names=["summary.json"])


def test_an_interrupted_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "table.csv"
    path.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(path) as temporary:
            temporary.write_text("half")
            raise RuntimeError("interrupted")
    assert path.read_text() == "old" and os.listdir(tmp_path) == ["table.csv"]


def test_a_set_of_files_is_replaced_together_or_not_at_all(tmp_path):
    paths = [tmp_path / "a.pt", tmp_path / "a.json"]
    with pytest.raises(RuntimeError):
        with atomic_paths(paths) as temporaries:
            temporaries[0].write_text("new")
            raise RuntimeError("interrupted before the second file")
    assert os.listdir(tmp_path) == []


def test_written_files_get_the_usual_permissions(tmp_path):
    mask = os.umask(0o022)
    try:
        path = write_json(tmp_path / "summary.json", {"a": 1})
    finally:
        os.umask(mask)
    assert path.stat().st_mode & 0o777 == 0o644  # not mkstemp's 0600


def test_json_is_strict_with_null_for_undefined_numbers(tmp_path):
    path = write_json(tmp_path / "s.json", {"rate": math.nan, "inf": [np.float32(math.inf)], "n": np.int64(3)})
    strict = json.loads(path.read_text(), parse_constant=lambda name: pytest.fail(f"non-strict JSON: {name}"))
    assert strict == {"rate": None, "inf": [None], "n": 3}
