"""The paper's centralized baseline: 3v3 teams that observe every agent (task option
``full_observation_teams``), filed as the architecture ``<model>_global``, playing one game
with local policies, each group observing as it was trained."""

import importlib.util
import shutil
from pathlib import Path

import pytest
import torch
from benchmarl.experiment import Experiment
from benchmarl.models import MlpConfig

from benchmarl_gaingain.evaluation import players_task_config, rollout_steps
from benchmarl_gaingain.export_policies import policy_folder
from benchmarl_gaingain.models import AttentionGainConfig
from benchmarl_gaingain.policy_io import export_group_policies, load_group_policy
from benchmarl_gaingain.transfer import robotarium
from test_robotarium_transfer import experiment_for
from test_simple_tag_3v3 import agent, place, vmas_env

TASK = "gaingain/simple_tag_3v3"
FLAGS = slice(12, 33, 5)  # the visibility flags of the 5 other agents

FAR_APART = {
    "pursuer_0": (-0.9, -0.9), "pursuer_1": (-0.9, 0.9), "pursuer_2": (0.9, -0.9),
    "evader_0": (0.9, 0.9), "evader_1": (0.0, 0.05), "evader_2": (0.1, -0.6),
}


def test_a_full_observation_team_sees_every_agent_and_the_others_are_unchanged():
    local, full = vmas_env(), vmas_env(full_observation_teams=["pursuer"])
    for env in (local, full):
        env.reset()
        place(env, FAR_APART)
    far_pursuer = full.scenario.observation(agent(full, "pursuer_0"))[0]
    assert torch.equal(far_pursuer[FLAGS], torch.ones(5))  # everyone, 1.3 to 2.5 m away
    torch.testing.assert_close(far_pursuer[18:20], torch.tensor([1.8, 1.8]))  # evader_0's offset
    assert local.scenario.observation(agent(local, "pursuer_0"))[0][FLAGS].sum() == 0  # nobody within 1 m
    for name in ("evader_0", "evader_1", "evader_2"):  # the evaders' observation: bit for bit the local game's
        assert torch.equal(full.scenario.observation(agent(full, name)), local.scenario.observation(agent(local, name)))


def test_unknown_full_observation_teams_are_named():
    with pytest.raises(ValueError, match=r"unknown teams \['adversary'\]; the teams are \('pursuer', 'evader'\)"):
        vmas_env(full_observation_teams=["adversary"])


def experiment(tmp_path, model, full_observation_teams) -> Experiment:
    return experiment_for(tmp_path, model=model, task_options={"full_observation_teams": list(full_observation_teams)})


@pytest.fixture(scope="module")
def policies(tmp_path_factory):
    """A global MLP (both teams see everyone), ours (local) and ours global (the authors'
    setting), exported and loaded."""
    loaded = {}
    for name, model, teams in (
        ("mlp_global", MlpConfig.get_from_yaml(), ("pursuer", "evader")),
        ("attention_gain", AttentionGainConfig.get_from_yaml(), ()),
        ("attention_gain_global", AttentionGainConfig.get_from_yaml(), ("pursuer", "evader")),
    ):
        run = experiment(tmp_path_factory.mktemp(name), model, teams)
        out = tmp_path_factory.mktemp("policies")
        assert policy_folder(out, run) == out / "mappo" / name
        files = export_group_policies(run, policy_folder(out, run))
        loaded[name] = {group: load_group_policy(path) for group, path in files.items()}
    return loaded


def test_a_global_policy_is_its_own_architecture(policies):
    assert {p.model_name for p in policies["mlp_global"].values()} == {"mlp_global"}
    assert {p.model_name for p in policies["attention_gain"].values()} == {"attention_gain"}


def test_global_and_local_players_share_one_game_each_group_observing_as_trained(policies):
    pursuer, evader = policies["mlp_global"]["pursuer"], policies["attention_gain"]["evader"]
    assert players_task_config([pursuer, evader])["full_observation_teams"] == ["pursuer"]
    assert players_task_config([policies["attention_gain"]["pursuer"], evader])["full_observation_teams"] == []
    played = rollout_steps([pursuer, evader], episodes=8, seed=0)
    assert (played["pursuer", "observation"][..., FLAGS] == 1).all()  # every agent, always
    evader_flags = played["evader", "observation"][..., FLAGS]
    offsets = played["evader", "observation"][..., 8:33].unflatten(-1, (5, 5))[..., :2]
    within = torch.linalg.vector_norm(offsets, dim=-1) <= 1.0
    assert torch.equal(evader_flags == 1, within & (evader_flags == 1)) and not (evader_flags == 1).all()


def test_the_robotarium_transfer_refuses_a_global_policy(policies, tmp_path):
    folder = tmp_path / "mlp_global"
    folder.mkdir()
    for group, policy in policies["mlp_global"].items():
        (folder / f"{group}.pt").write_bytes(Path(policy.source).read_bytes())
    with pytest.raises(ValueError, match=r"pursuer.pt was trained with full_observation_teams=\['pursuer', 'evader'\]"):
        robotarium.load_team_policies(folder)


def load_paired_test():
    spec = importlib.util.spec_from_file_location("paired_test", Path(__file__).parents[1] / "eval" / "paired_test.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_with_a_global_mlp_it_is_the_headline_mlp_and_the_local_one_an_extra_row():
    paired_test = load_paired_test()
    local_only = {(a, r): None for a in ("attention_gain", "mlp", "radius_gnn") for r in ("pursuer", "evader")}
    assert paired_test.architectures(local_only) == ("attention_gain", "mlp", "radius_gnn")
    assert paired_test.headline_architectures(local_only) == ("attention_gain", "mlp", "radius_gnn")
    with_global = {**local_only, **{("mlp_global", r): None for r in ("pursuer", "evader")}}
    assert paired_test.architectures(with_global) == ("attention_gain", "mlp_global", "mlp", "radius_gnn")
    assert paired_test.headline_architectures(with_global) == ("attention_gain", "mlp_global", "radius_gnn")
    global_only = {key: None for key in with_global if key[0] != "mlp"}  # a --headline-only load
    assert paired_test.architectures(global_only) == ("attention_gain", "mlp_global", "radius_gnn")


def test_beside_a_global_mlp_the_headline_needs_no_local_one(policies, tmp_path):
    paired_test = load_paired_test()
    for name in ("attention_gain", "mlp_global"):
        (tmp_path / name).mkdir()
        for group, policy in policies[name].items():
            (tmp_path / name / f"{group}.pt").write_bytes(Path(policy.source).read_bytes())
    with pytest.raises(FileNotFoundError, match="architecture 'mlp'"):
        paired_test.load_folder(tmp_path)
    with pytest.raises(FileNotFoundError, match="architecture 'radius_gnn'"):  # the next one it needs
        paired_test.load_folder(tmp_path, headline_only=True)


def test_beside_a_global_ours_every_challenged_architecture_is_global(policies, tmp_path):
    """The authors' setting: ours global is compared with the global MLP and the global GNN,
    never with the local architectures, and a missing global GNN is named."""
    paired_test = load_paired_test()
    every_team_global = {(a, r): None for a in ("attention_gain_global", "mlp_global", "radius_gnn_global")
                         for r in ("pursuer", "evader")}
    expected = ("attention_gain_global", "mlp_global", "radius_gnn_global")
    assert paired_test.architectures(every_team_global) == expected
    assert paired_test.headline_architectures(every_team_global) == expected
    for name in ("attention_gain_global", "mlp_global"):
        (tmp_path / name).mkdir()
        for group, policy in policies[name].items():
            (tmp_path / name / f"{group}.pt").write_bytes(Path(policy.source).read_bytes())
    shutil.copytree(tmp_path / "mlp_global", tmp_path / "radius_gnn")  # a local folder is not even read
    with pytest.raises(FileNotFoundError, match="architecture 'radius_gnn_global'"):
        paired_test.load_folder(tmp_path, ours="attention_gain_global")


def test_an_export_of_a_run_whose_teams_observe_differently_is_refused(tmp_path):
    run = experiment(tmp_path, MlpConfig.get_from_yaml(), ["evader"])
    with pytest.raises(ValueError, match=r"full_observation_teams=\['evader'\] covers only some of the groups \['evader', 'pursuer'\]"):
        policy_folder(tmp_path / "policies", run)
    # one policy of it is one architecture: the evader's is global, the pursuer's local
    files = export_group_policies(run, tmp_path / "by_hand")
    assert {g: load_group_policy(path).model_name for g, path in files.items()} == {"pursuer": "mlp", "evader": "mlp_global"}
