"""Writing policy files with export_policies: runs that would share a folder or mix tasks are
refused before anything is written, earlier exports are replaced only with --overwrite, odd
and damaged checkpoints are errors naming them, and the command line refuses meaningless values."""

import os
import re
import shutil
import sys
import tempfile

import pytest
import torch
from benchmarl.algorithms import MappoConfig
from benchmarl.environments import VmasTask
from benchmarl.experiment import Experiment
from benchmarl.models import MlpConfig

from benchmarl_gaingain import export_policies
from benchmarl_gaingain.export_policies import checkpoint_teams, export_runs
from benchmarl_gaingain.output_files import OutputExistsError
from benchmarl_gaingain.policy_io import export_group_policies, load_group_policy
from test_plugin import tiny_experiment_config


def tiny_run(root, task, seed):
    """One tiny MAPPO MLP training iteration saved below ``root`` (a run folder with config.pkl
    and checkpoints/checkpoint_100.pt, as BenchMARL writes without hydra)."""
    task = task.get_from_yaml()
    task.config["max_steps"] = 20
    config = tiny_experiment_config(root)
    config.checkpoint_at_end = True
    experiment = Experiment(
        task=task,
        algorithm_config=MappoConfig.get_from_yaml(),
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=seed,
        config=config,
    )
    experiment.run()
    return experiment.folder_name


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Three runs that export_policies maps to one folder, mappo/mlp: two of vmas/simple_tag and
    one of vmas/balance, each below a root of its own."""
    tasks = {
        "tag": (VmasTask.SIMPLE_TAG, 0),
        "tag_again": (VmasTask.SIMPLE_TAG, 1),
        "balance": (VmasTask.BALANCE, 0),
    }
    roots = {name: tmp_path_factory.mktemp(name) for name in tasks}
    return {name: (roots[name], tiny_run(roots[name], task, seed)) for name, (task, seed) in tasks.items()}


def test_runs_of_different_tasks_are_refused_before_anything_is_written(runs, tmp_path):
    (tag_root, tag_run), (balance_root, balance_run) = runs["tag"], runs["balance"]
    with pytest.raises(ValueError, match=r"runs are of different tasks .* export each task with its own --out") as error:
        export_runs([tag_root, balance_root], tmp_path / "policies")
    assert f"vmas/simple_tag: {tag_run}" in str(error.value) and f"vmas/balance: {balance_run}" in str(error.value)
    assert not (tmp_path / "policies").exists()


def test_two_runs_with_one_folder_are_refused_before_anything_is_written(runs, tmp_path):
    (tag_root, tag_run), (again_root, again_run) = runs["tag"], runs["tag_again"]
    folder = tmp_path / "policies" / "mappo" / "mlp"
    message = f"runs {tag_run} and {again_run} would all export to {folder}"
    with pytest.raises(ValueError, match=re.escape(message)):
        export_runs([tag_root, again_root], tmp_path / "policies")
    assert not (tmp_path / "policies").exists()


def test_an_earlier_export_is_replaced_only_with_overwrite_and_entirely(runs, tmp_path):
    tag_root, tag_run = runs["tag"]
    out, folder = tmp_path / "policies", tmp_path / "policies" / "mappo" / "mlp"
    (written,) = export_runs([tag_root], out).values()
    assert {path.name for path in folder.iterdir()} == {"adversary.pt", "agent.pt"}
    before = {path: path.read_bytes() for path in written.values()}
    existing = rf"{re.escape(str(folder))} of run .* already holds adversary.pt, agent.pt; pass --overwrite"
    with pytest.raises(OutputExistsError, match=existing):
        export_runs([tag_root], out)
    assert {path: path.read_bytes() for path in written.values()} == before
    export_runs([tag_root], out, overwrite=True)
    assert load_group_policy(written["agent"]).task_name == "vmas/simple_tag"
    (folder / "evader.pt").write_bytes(b"an earlier export's")  # would stay beside the new policies
    with pytest.raises(OutputExistsError, match=r"holds evader.pt, which exporting run .* would not replace"):
        export_runs([tag_root], out, overwrite=True)


def test_checkpoints_of_other_names_are_refused_by_name(runs, tmp_path):
    run = shutil.copytree(runs["tag"][1], tmp_path / "runs" / "run")
    shutil.copy(run / "checkpoints" / "checkpoint_100.pt", run / "checkpoints" / "checkpoint_best.pt")
    odd_name = r"checkpoint_best\.pt is not named as BenchMARL names its checkpoints, checkpoint_<frames>\.pt"
    with pytest.raises(ValueError, match=odd_name):
        export_runs([tmp_path / "runs"], tmp_path / "policies")
    assert not (tmp_path / "policies").exists()


def test_a_truncated_checkpoint_is_an_error_naming_it(runs, tmp_path):
    run = shutil.copytree(runs["tag"][1], tmp_path / "runs" / "run")
    checkpoint = run / "checkpoints" / "checkpoint_100.pt"
    checkpoint.write_bytes(checkpoint.read_bytes()[:1000])
    unreadable = re.escape(f"{checkpoint} is not a benchmarl-gaingain policy file") + ".*it cannot be read"
    with pytest.raises(ValueError, match=unreadable):
        export_runs([tmp_path / "runs"], tmp_path / "policies")
    assert not (tmp_path / "policies").exists()


def test_the_selection_reloads_teams_without_leaving_files(runs, tmp_path, monkeypatch):
    temporary = tmp_path / "tmp"
    temporary.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temporary))
    teams = checkpoint_teams(runs["tag"][1] / "checkpoints" / "checkpoint_100.pt")
    assert set(teams) == {"pursuer", "evader"}
    assert os.listdir(temporary) == []


def test_a_policy_that_could_not_be_loaded_is_not_written(tmp_path):
    """Dropout (as an MLP's activation) is none of the classes a load allows (layers,
    activations, graph convolutions, configs), so loads refuse it: the export does first."""
    task = VmasTask.SIMPLE_TAG.get_from_yaml()
    model = MlpConfig.get_from_yaml()
    model.activation_class = torch.nn.Dropout
    experiment = Experiment(
        task=task,
        algorithm_config=MappoConfig.get_from_yaml(),
        model_config=model,
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=0,
        config=tiny_experiment_config(tmp_path),
    )
    refused = r"group 'adversary' .* pickles torch\.nn\.modules\.dropout\.Dropout, which load_group_policy refuses"
    with pytest.raises(ValueError, match=refused):
        export_group_policies(experiment, tmp_path / "policies")
    assert list((tmp_path / "policies").glob("*")) == []


@pytest.mark.parametrize(
    "option, value, message",
    [
        ("--validation-episodes", "0", "0: expected an integer of at least 1"),
        ("--validation-seed", "-1", "-1: expected an integer of at least 0"),
        ("--alpha", "1.5", "1.5: expected a significance level strictly between 0 and 1"),
        ("--alpha", "0", "0.0: expected a significance level strictly between 0 and 1"),
    ],
)
def test_meaningless_options_are_refused_by_the_command_line(monkeypatch, capsys, option, value, message):
    argv = ["export_policies", "runs", "--select", "better-than-random", option, value]
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit):
        export_policies.main()
    assert f"argument {option}: {message}" in capsys.readouterr().err


def test_exporting_a_run_leaves_its_folder_as_it_was(runs, tmp_path):
    """BenchMARL's reload rewrites the run's config.pkl and hparams in the run's (save) folder;
    export_policies reloads a mirror of it instead."""
    root = tmp_path / "runs"
    run = shutil.copytree(runs["tag"][1], root / runs["tag"][1].name)
    saved_to = runs["tag"][0]  # the run's save_folder, in its config.pkl

    def contents():
        return {path: path.read_bytes() for folder in (root, saved_to) for path in sorted(folder.rglob("*")) if path.is_file()}

    before = contents()
    export_runs([root], tmp_path / "policies")
    load_group_policy(run / "checkpoints" / "checkpoint_100.pt", group="agent")
    assert contents() == before
