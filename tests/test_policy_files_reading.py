"""Reading policy files and checkpoints: nothing in a file runs, a damaged or foreign file is an
error naming it and what was expected, and a load leaves no folder behind."""

import os
import re
import tempfile
from pathlib import Path

import pytest
import torch
from benchmarl.algorithms import MappoConfig
from benchmarl.models import MlpConfig

from benchmarl_gaingain.policy_io import (
    export_group_policies,
    FORMAT,
    load_group_policy,
    read_policy_or_checkpoint,
    untrained_like,
)
from test_plugin import tiny_experiment_config, tiny_simple_tag_run

EXPECTED = re.escape(f"a benchmarl-gaingain policy file ({FORMAT}) or a BenchMARL checkpoint")


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny MAPPO MLP run on vmas/simple_tag: its policy files and its BenchMARL checkpoint."""
    tmp = tmp_path_factory.mktemp("run")
    config = tiny_experiment_config(tmp)
    config.checkpoint_at_end = True
    mlp = MlpConfig.get_from_yaml()
    experiment = tiny_simple_tag_run(tmp, MappoConfig.get_from_yaml(), mlp, mlp, config=config)
    (checkpoint,) = (experiment.folder_name / "checkpoints").glob("checkpoint_*.pt")
    return export_group_policies(experiment, tmp / "policies"), checkpoint


class CreatesFile:
    """Unpickled by a loader that runs the file's code, it creates ``marker``."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return open, (self.marker, "w")


@pytest.mark.parametrize("shape", ["policy file", "checkpoint"])
def test_a_file_that_would_run_code_is_refused_and_nothing_runs(tmp_path, shape):
    marker = tmp_path / "created_by_the_file"
    payload = {"format": FORMAT} if shape == "policy file" else {"state": {}, "loss_agent": {}}
    path = tmp_path / "malicious.pt"
    torch.save({**payload, "payload": CreatesFile(marker)}, path)
    assert torch.serialization.get_unsafe_globals_in_checkpoint(path) == ["io.open"]  # the file does name it
    with pytest.raises(ValueError, match=rf"{re.escape(str(path))} is refused: it pickles io\.open"):
        load_group_policy(path, group="agent")
    assert not marker.exists()


UNREADABLE = f"is not {EXPECTED}: it cannot be read"
DAMAGED = {  # kind -> the error after the file's name (a regex)
    "empty": UNREADABLE,
    "truncated": UNREADABLE,
    "text": UNREADABLE,
    "plain pickle": UNREADABLE,
    "a list": re.escape(f"is neither a benchmarl-gaingain policy file ({FORMAT}) nor a BenchMARL checkpoint"),
    "no weights": re.escape(f"is not a complete {FORMAT} policy file: it lacks state_dict"),
    "another format": re.escape(f"is a policy file of format 'benchmarl-gaingain/policy/0'; expected {FORMAT}"),
}


def damaged_content(policy_file, kind):
    """The bytes, or the torch.save payload, of a damaged or foreign file of ``kind``."""
    content = policy_file.read_bytes()
    payload = torch.load(policy_file, weights_only=False)  # our own file, written by the fixture
    return {
        "empty": b"",
        "truncated": content[: len(content) // 2],
        "text": b"not a policy\n",
        "plain pickle": b"\x80\x04K\x01.",
        "a list": [1, 2],
        "no weights": {key: value for key, value in payload.items() if key != "state_dict"},
        "another format": {**payload, "format": "benchmarl-gaingain/policy/0"},
    }[kind]


@pytest.mark.parametrize("kind", list(DAMAGED))
def test_damaged_and_foreign_files_are_errors_naming_the_file(trained, tmp_path, kind):
    files, _ = trained
    content, message = damaged_content(files["agent"], kind), DAMAGED[kind]
    path = tmp_path / f"{kind.replace(' ', '_')}.pt"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        torch.save(content, path)
    with pytest.raises(ValueError, match=re.escape(str(path)) + " " + message):
        load_group_policy(path)


def test_a_truncated_checkpoint_is_an_error_naming_it(trained, tmp_path):
    _, checkpoint = trained
    truncated = tmp_path / "checkpoints" / checkpoint.name
    truncated.parent.mkdir()
    truncated.write_bytes(checkpoint.read_bytes()[:-100])
    with pytest.raises(ValueError, match=f"{re.escape(str(truncated))} is not {EXPECTED}: it cannot be read"):
        load_group_policy(truncated, group="agent")


def test_loads_leave_no_folder_behind(trained, tmp_path, monkeypatch):
    files, checkpoint = trained
    temporary = tmp_path / "tmp"
    temporary.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temporary))
    policy = load_group_policy(files["adversary"])
    from_checkpoint = load_group_policy(checkpoint, group="agent")
    untrained = untrained_like(policy, seed=1)
    assert os.listdir(temporary) == []
    for loaded in (policy, from_checkpoint, untrained):
        assert not loaded.experiment.folder_name.exists()  # BenchMARL's folder of the rebuilt experiment
    # an explicit scratch folder is the caller's: the load writes there and leaves it
    kept = load_group_policy(files["agent"], scratch=tmp_path / "scratch")
    assert kept.experiment.folder_name.parent == tmp_path / "scratch" and kept.experiment.folder_name.is_dir()


COMMITTED = sorted((Path(__file__).resolve().parents[1] / "policies").rglob("*.pt"))


@pytest.mark.parametrize("path", COMMITTED, ids=lambda path: str(path.relative_to(path.parents[2])))
def test_every_committed_policy_reads_with_weights_only_and_the_same_weights(path):
    read = read_policy_or_checkpoint(path)
    trusted = torch.load(path, map_location="cpu", weights_only=False)  # the repository's own file
    assert read.keys() == trusted.keys() and read["format"] == FORMAT
    assert repr(read["model_config"]) == repr(trusted["model_config"])
    for name, value in trusted["state_dict"].items():
        if isinstance(value, torch.Tensor):
            assert torch.equal(read["state_dict"][name], value) and read["state_dict"][name].dtype == value.dtype, name
        else:
            assert read["state_dict"][name] == value, name


def test_policies_with_any_torch_activation_load(tmp_path):
    """Users train with ReLU, ELU, ...: every torch.nn activation class is allowed in a file."""
    from benchmarl_gaingain.policy_io import read_policy_or_checkpoint

    path = tmp_path / "activations.pt"
    torch.save({"classes": [torch.nn.ReLU, torch.nn.ELU, torch.nn.GELU, torch.nn.Tanh]}, path)
    assert read_policy_or_checkpoint(path)["classes"][0] is torch.nn.ReLU
