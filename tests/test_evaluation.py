"""Batched games between exported policies and the paired comparison on them."""

import dataclasses

import pytest
import torch
from benchmarl.algorithms import MappoConfig
from benchmarl.models import MlpConfig

from benchmarl_gaingain.evaluation import compare, compare_role, game_roles, play, play_role, rollout_steps
from benchmarl_gaingain.models import AttentionGainConfig
from benchmarl_gaingain.models.radius_gnn import RadiusGnnConfig
from benchmarl_gaingain.policy_io import export_group_policies, load_group_policy
from test_perimeter_defence import tiny_experiment
from test_plugin import tiny_simple_tag_run

# Attackers spawn just outside the disc, so that untrained policies breach in some episodes.
CLOSE_ATTACK = {"attacker": {"n_agents": 2, "spawn_radius": [0.52, 0.62]}, "defender": {"n_agents": 1}}


@pytest.fixture(scope="module")
def policies(tmp_path_factory):
    files = {}
    for name, model in (("attention_gain", AttentionGainConfig), ("mlp", MlpConfig)):
        tmp = tmp_path_factory.mktemp(name)
        experiment = tiny_simple_tag_run(
            tmp, MappoConfig.get_from_yaml(), model.get_from_yaml(), MlpConfig.get_from_yaml(), seed=1, max_steps=25
        )
        exported = export_group_policies(experiment, tmp / "policies")
        files[name] = {group: load_group_policy(path, scratch=tmp) for group, path in exported.items()}
    return files


def test_play_is_batched_and_repeatable(policies):
    ours = policies["attention_gain"]
    first = play(ours["adversary"], ours["agent"], episodes=16, seed=4)
    again = play(ours["adversary"], ours["agent"], episodes=16, seed=4)
    assert first.shape == (16,) and first.dtype == torch.int64
    assert torch.equal(first, again)
    assert 0 <= first.min() and first.max() <= 25  # one evader, 25 steps


def test_a_policy_against_itself_ties_every_episode(policies):
    ours = policies["attention_gain"]
    result = compare(ours["adversary"], ours["adversary"], ours["agent"], role="pursuer", episodes=12).result
    assert (result.wins, result.losses, result.ties) == (0, 0, 12)
    assert result.p_value == 1.0 and not result.rejected


def test_comparison_counts_every_episode_once(policies):
    ours, mlp = policies["attention_gain"], policies["mlp"]
    comparison = compare(ours["agent"], mlp["agent"], ours["adversary"], role="evader", episodes=20, seed=2)
    r = comparison.result
    assert r.wins + r.losses + r.ties == 20
    assert comparison.to_row()["candidate"] == "attention_gain" and comparison.to_row()["challenged"] == "mlp"


def test_paired_games_start_every_episode_from_the_same_state_whoever_plays(policies):
    ours, mlp = policies["attention_gain"], policies["mlp"]
    # the same evaders against two different pursuer policies, as in one comparison of paired_test
    with_ours = rollout_steps([ours["adversary"], mlp["agent"]], episodes=8, seed=3)
    with_mlp = rollout_steps([mlp["adversary"], mlp["agent"]], episodes=8, seed=3)
    for group in ("adversary", "agent"):
        first, second = with_ours[group, "observation"][:, 0], with_mlp[group, "observation"][:, 0]
        assert torch.equal(first, second)  # bit for bit, in every episode
        assert not torch.equal(first[0], first[1])  # and the episodes differ from each other
    # the pairing is of initial conditions only: the two pursuer policies then act differently
    assert not torch.equal(with_ours["adversary", "action"], with_mlp["adversary", "action"])
    other_seed = rollout_steps([ours["adversary"], mlp["agent"]], episodes=8, seed=4)
    assert not torch.equal(other_seed["agent", "observation"][:, 0], with_ours["agent", "observation"][:, 0])


def test_role_mismatch_names_the_file(policies):
    ours = policies["attention_gain"]
    with pytest.raises(ValueError, match="the pursuer of task 'vmas/simple_tag' is group 'adversary'"):
        play(ours["agent"], ours["agent"], episodes=2, seed=0)


@pytest.fixture(scope="module")
def perimeter_policies(tmp_path_factory):
    files = {}
    for name, model in (("mlp", MlpConfig), ("radius_gnn", RadiusGnnConfig)):
        tmp = tmp_path_factory.mktemp(f"perimeter_{name}")
        experiment = tiny_experiment(tmp, model.get_from_yaml(), teams=CLOSE_ATTACK)
        experiment.run()
        exported = export_group_policies(experiment, tmp / "policies")
        files[name] = {group: load_group_policy(path, scratch=tmp) for group, path in exported.items()}
    return files


@pytest.mark.parametrize("role, more_wins", [("attacker", True), ("defender", False)])
def test_perimeter_team_wins_by_breaches_in_its_direction(perimeter_policies, role, more_wins):
    mlp, gnn = perimeter_policies["mlp"], perimeter_policies["radius_gnn"]
    assert game_roles(mlp[role]) == {"attacker": "attacker", "defender": "defender"}
    other = "defender" if role == "attacker" else "attacker"
    comparison = compare_role(mlp[role], gnn[role], [mlp[other]], role, episodes=24, seed=1)
    ours = play_role(mlp[role], [mlp[other]], role, episodes=24, seed=1)
    theirs = play_role(gnn[role], [mlp[other]], role, episodes=24, seed=1)
    r = comparison.result
    assert r.wins + r.losses > 0  # the fixture's close attacks make some episodes decisive
    assert (r.wins, r.losses) == (
        (int((ours > theirs).sum()), int((ours < theirs).sum()))
        if more_wins
        else (int((ours < theirs).sum()), int((ours > theirs).sum()))
    )
    row = comparison.to_row()
    assert row["role"] == role and row["opponent"] == "mlp"
    assert row["candidate_mean_breaches"] == pytest.approx(ours.float().mean().item())


def test_perimeter_comparison_needs_every_other_team(perimeter_policies):
    mlp = perimeter_policies["mlp"]
    with pytest.raises(ValueError, match=r"needs one policy per group \['attacker', 'defender'\]"):
        play_role(mlp["defender"], [], "defender", episodes=2, seed=0)
    with pytest.raises(ValueError, match="the attacker of task 'gaingain/perimeter_defence' is group 'attacker'"):
        play_role(mlp["defender"], [mlp["attacker"]], "attacker", episodes=2, seed=0)


def test_players_of_different_games_are_refused(policies):
    ours = policies["attention_gain"]
    other_game = dataclasses.replace(ours["agent"], task_config={**ours["agent"].task_config, "num_landmarks": 4})
    with pytest.raises(ValueError, match="different 'vmas/simple_tag' games: .*num_landmarks"):
        play(ours["adversary"], other_game, episodes=2, seed=0)
