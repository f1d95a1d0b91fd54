"""The robustness experiment on the committed MAPPO 3v3 policies: its rollout is the evaluation's
game, GNNs read flags without changing the nominal game, links at p = 1 and empty teams have
their effect on catches, and --quick writes its files end to end."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from benchmarl_gaingain.evaluation import play as evaluation_play
from benchmarl_gaingain.experiments import robustness
from benchmarl_gaingain.models.radius_gnn import RadiusGnn
from test_outputs_cli import strict_json

POLICIES = Path(__file__).resolve().parents[1] / "policies" / "mappo"
EPISODES, SHORT = 6, {"max_steps": 30}


@pytest.fixture(scope="module")
def policy_set(tmp_path_factory):
    return robustness.load_policy_set(POLICIES, tmp_path_factory.mktemp("scratch"))


def self_play(policy_set, architecture):
    return {group: architecture for group in policy_set.groups}


def test_policies_load_with_gnn_edges_from_flags(policy_set):
    committed = sorted(folder.name for folder in POLICIES.iterdir() if folder.is_dir())
    assert policy_set.architectures == committed and {"attention_gain", "mlp", "radius_gnn"} <= set(committed)
    assert policy_set.groups == ["pursuer", "evader"]
    for group, flags in (("pursuer", [12, 17]), ("evader", [27, 32])):
        gnns = [m for m in policy_set.policies["radius_gnn", group].policy.modules() if isinstance(m, RadiusGnn)]
        assert [gnn.edge_flag_indices for gnn in gnns] == [flags]


def test_nominal_games_are_the_evaluations_games(policy_set):
    """With nothing failing the GNN's flag graph is its radius graph: catches equal
    evaluation.play's with the policies as trained."""
    for architecture in policy_set.architectures:
        ours = robustness.play(policy_set, self_play(policy_set, architecture), {}, EPISODES, seed=3)
        pursuer, evader = (policy_set.policies[architecture, g] for g in ("pursuer", "evader"))
        reference = evaluation_play(pursuer, evader, EPISODES, seed=3).numpy()
        np.testing.assert_array_equal(ours, reference)


def test_link_failures_and_empty_teams_change_catches(policy_set):
    players = self_play(policy_set, "attention_gain")
    nominal = robustness.play(policy_set, players, SHORT, EPISODES, seed=0)
    blind = robustness.play(policy_set, players, {**SHORT, "link_failure_probability": 1.0}, EPISODES, seed=0)
    no_pursuers = robustness.play(policy_set, players, {**SHORT, "team_changes": {"pursuer": [[0, 0]]}}, EPISODES, 0)
    assert not np.array_equal(blind, nominal)  # p = 1: the agents act on themselves and the obstacles only
    assert (no_pursuers == 0).all() and nominal.sum() > 0


def test_unknown_task_and_opponents_are_rejected(policy_set):
    with pytest.raises(ValueError, match="no robustness protocol for task 'vmas/balance'"):
        robustness.protocol_of("vmas/balance")
    with pytest.raises(ValueError, match="--fixed-opponents 'gnn' is not one of the architectures"):
        robustness.matches(policy_set, "pursuer", "gnn")


def test_quick_run_writes_tables_summary_and_figure(tmp_path):
    out = tmp_path / "robustness"
    robustness.main(["--policies", str(POLICIES), "--quick", "--episodes", "4", "--out", str(out)])
    links, teams = pd.read_csv(out / "link_failures.csv"), pd.read_csv(out / "team_changes.csv")
    columns = ["task", "architecture", "role", "opponent", "metric", "mean", "ci_low", "ci_high", "std", "episodes"]
    assert set(columns + ["link_failure_probability"]) <= set(links.columns)
    assert set(columns + ["setting", "team_changes"]) <= set(teams.columns)
    assert sorted(links.link_failure_probability.unique()) == [0.0, 0.5]
    # Every architecture self-plays and plays pursuer against the attention_gain evaders.
    architectures = sorted(folder.name for folder in POLICIES.iterdir() if folder.is_dir())
    assert len(links) == len(architectures) * 2 * 2 and set(links.role) == {"all", "pursuer"}
    assert set(links[links.role == "pursuer"].opponent) == {"attention_gain"}
    assert (links.episodes == 4).all() and (links.metric == "catches").all()
    for table in (links, teams):
        assert (table.ci_low <= table["mean"]).all() and (table["mean"] <= table.ci_high).all()
    assert {"none", "pursuer 3->2 @10", "evader 3->2 @10"} <= set(teams.setting)
    beyond = teams[teams.setting.str.startswith("num_pursuers=5")]
    assert list(beyond.architecture) == ["attention_gain"] and "beyond the trained team size" in beyond.note.iloc[0]
    summary = strict_json((out / "summary.json").read_text())
    assert summary["seed"] == 0 and summary["quick"] and summary["versions"]["vmas"]
    assert "--quick" in summary["command"]
    assert set(summary["degradation"]) == {f"{a} ({r})" for a in architectures for r in ("all", "pursuer")}
    assert (out / "robustness.png").stat().st_size > 10_000


def test_perimeter_defence_plugs_in_with_its_varied_team_and_flags():
    from benchmarl_gaingain.evaluation import game_of
    from benchmarl_gaingain.tasks.perimeter_defence import TASK_NAME, teammate_flag_indices

    protocol = robustness.protocol_of(TASK_NAME)
    config = {"teams": {"attacker": {"n_agents": 2}, "defender": {"n_agents": 3}, "scout": {"n_agents": 2}}}
    assert protocol.varied_team == "defender" and game_of(TASK_NAME).metric_name == "breaches"
    assert protocol.teammate_flag_indices("defender", config) == teammate_flag_indices(config, "defender") == [18, 23]
    settings = robustness.team_change_settings({"attacker": 2, "defender": 3, "scout": 1}, 50, quick=False)
    assert settings["defender 3->1 @50"] == {"defender": [[50, 1]]} and "attacker 2->1 @50" in settings
    assert not any(name.startswith("scout") for name in settings)  # a team of one cannot shrink


class Played(Exception):
    """Carries the team that robustness.play hands to the rollout."""


def test_each_player_keeps_the_observation_it_was_trained_on(policy_set, monkeypatch):
    from dataclasses import replace

    from benchmarl_gaingain.evaluation import players_task_config

    global_pursuer = policy_set.policies["mlp", "pursuer"]
    config = {**global_pursuer.task_config, "full_observation_teams": ["pursuer", "evader"]}
    policies = {**policy_set.policies, ("mlp", "pursuer"): replace(global_pursuer, task_config=config)}

    def rollout(team, episodes, seed):
        raise Played(team)

    monkeypatch.setattr(robustness.evaluation, "rollout", rollout)
    with pytest.raises(Played) as played:
        robustness.play(replace(policy_set, policies=policies), {"pursuer": "mlp", "evader": "attention_gain"},
                        {"link_failure_probability": 0.5}, episodes=2, seed=0)
    team = played.value.args[0]
    assert players_task_config(team)["full_observation_teams"] == ["pursuer"]  # the MLP's pursuers see everyone
    assert all(player.task_config["link_failure_probability"] == 0.5 for player in team)
