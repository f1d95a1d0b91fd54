"""Exported policy files: round trip, checkpoints, and the errors a user sees."""

import pytest
import torch
from benchmarl.algorithms import MaddpgConfig, MappoConfig
from benchmarl.models import MlpConfig
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from benchmarl_gaingain.models import AttentionGainConfig
from benchmarl_gaingain.policy_io import export_group_policies, load_group_policy
from test_plugin import tiny_experiment_config, tiny_simple_tag_run


@pytest.fixture(scope="module", params=[MappoConfig, MaddpgConfig], ids=["mappo", "maddpg"])
def trained(request, tmp_path_factory):
    tmp = tmp_path_factory.mktemp(request.param.__name__)
    config = tiny_experiment_config(tmp)
    config.checkpoint_at_end = True
    experiment = tiny_simple_tag_run(
        tmp, request.param.get_from_yaml(), AttentionGainConfig.get_from_yaml(), MlpConfig.get_from_yaml(), seed=3, config=config
    )
    return experiment, export_group_policies(experiment, tmp / "policies")


def deterministic_actions(policy, experiment, group):
    spec = experiment.observation_spec[group]
    torch.manual_seed(0)
    td = TensorDict({group: spec.rand((7,))}, batch_size=(7,))
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        return policy(td)[group, "action"]


def test_exported_policy_reloads_to_the_same_weights_and_actions(trained, tmp_path):
    experiment, files = trained
    assert set(files) == {"adversary", "agent"}
    loaded = load_group_policy(files["adversary"], expected_task="vmas/simple_tag", scratch=tmp_path)
    assert loaded.model_name == "attention_gain" and loaded.frames == experiment.total_frames > 0
    original = experiment.group_policies["adversary"].state_dict()
    for name, value in loaded.policy.state_dict().items():
        assert torch.equal(value, original[name]), name
    torch.testing.assert_close(
        deterministic_actions(loaded.policy, experiment, "adversary"),
        deterministic_actions(experiment.group_policies["adversary"], experiment, "adversary"),
    )


def last_checkpoint(experiment):
    return sorted((experiment.folder_name / "checkpoints").glob("checkpoint_*.pt"))[-1]


def test_benchmarl_checkpoint_loads_through_the_same_function(trained, tmp_path):
    experiment, _ = trained
    checkpoint = last_checkpoint(experiment)
    loaded = load_group_policy(checkpoint, group="agent", scratch=tmp_path)
    original = experiment.group_policies["agent"].state_dict()
    for name, value in loaded.policy.state_dict().items():
        assert torch.equal(value, original[name]), name


def test_errors_name_the_file_and_what_was_expected(trained, tmp_path):
    _, files = trained
    with pytest.raises(FileNotFoundError, match="nowhere.pt"):
        load_group_policy(tmp_path / "nowhere.pt")
    with pytest.raises(ValueError, match="group 'adversary', expected group 'agent'"):
        load_group_policy(files["adversary"], group="agent", scratch=tmp_path)
    with pytest.raises(ValueError, match="trained on task 'vmas/simple_tag', expected 'vmas/balance'"):
        load_group_policy(files["adversary"], expected_task="vmas/balance", scratch=tmp_path)
    junk = tmp_path / "junk.pt"
    torch.save({"weights": 1}, junk)
    with pytest.raises(ValueError, match="junk.pt is neither"):
        load_group_policy(junk)
    with pytest.raises(ValueError, match="name the group"):
        load_group_policy(last_checkpoint(trained[0]))


def test_export_runs_writes_algorithm_and_architecture_folders(tmp_path):
    from benchmarl_gaingain.export_policies import export_runs
    from test_plugin import run_benchmarl

    done = run_benchmarl(tmp_path / "runs", "algorithm=mappo", "model=attention_gain", "task=vmas/simple_tag")
    assert done.returncode == 0, done.stderr[-2000:]
    written = export_runs([tmp_path / "runs"], tmp_path / "policies")
    (files,) = written.values()
    assert files["adversary"] == tmp_path / "policies" / "mappo" / "attention_gain" / "adversary.pt"
    loaded = load_group_policy(files["agent"], expected_task="vmas/simple_tag", scratch=tmp_path)
    assert loaded.frames == 100 and loaded.algorithm == "mappo"
    with pytest.raises(FileNotFoundError, match="no BenchMARL checkpoints"):
        export_runs([tmp_path / "policies"], tmp_path / "elsewhere")
