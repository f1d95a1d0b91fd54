"""Checkpoint selection of export_policies: the latest checkpoint whose teams beat random players."""

from pathlib import Path

import pytest

from benchmarl_gaingain.export_policies import NoCheckpointBetterThanRandom, export_runs, select_better_than_random
from benchmarl_gaingain.policy_io import load_group_policy, untrained_like

POLICIES = Path(__file__).resolve().parents[1] / "policies" / "mappo"
ROLES = ("pursuer", "evader")


@pytest.fixture(scope="module")
def teams(tmp_path_factory):
    """The committed MAPPO MLP teams (both beat random players), and the same with pursuers
    that stand still (an untrained attention_gain has zero gains): random pursuers catch more."""
    scratch = tmp_path_factory.mktemp("scratch")
    mlp = {role: load_group_policy(POLICIES / "mlp" / f"{role}.pt", scratch=scratch) for role in ROLES}
    ours = load_group_policy(POLICIES / "attention_gain" / "pursuer.pt", scratch=scratch)
    return mlp, {**mlp, "pursuer": untrained_like(ours, seed=0)}


def test_the_latest_checkpoint_whose_teams_all_beat_random_players_is_selected(teams):
    trained, standing_pursuers = teams
    frames, table = select_better_than_random(
        [(1, lambda: trained), (2, lambda: standing_pursuers)], episodes=100, seed=1000
    )
    assert frames == 1
    assert table["frames"].tolist() == [2] * 4 + [1] * 4  # latest first, 2 roles x 2 opponents
    assert set(table["opponent"]) == {"co-trained", "random"}
    latest = table[table["frames"] == 2]
    assert not latest[latest["role"] == "pursuer"]["rejected"].any()
    assert (latest[latest["role"] == "pursuer"]["win_rate"] < 0.5).all()
    assert table[table["frames"] == 1]["rejected"].all()


def test_no_passing_checkpoint_is_an_error_with_every_test(teams):
    _, standing_pursuers = teams
    with pytest.raises(NoCheckpointBetterThanRandom, match=r"frames tried, latest first: \[5\]") as failure:
        select_better_than_random([(5, lambda: standing_pursuers)], episodes=20, seed=1000)
    assert len(failure.value.table) == 4 and set(failure.value.table["frames"]) == {5}


def test_export_with_selection_names_the_run_and_writes_its_table(tmp_path, monkeypatch):
    from test_plugin import run_benchmarl

    from benchmarl_gaingain import export_policies

    done = run_benchmarl(tmp_path / "runs", "algorithm=mappo", "model=layers/mlp", "task=vmas/simple_tag")
    assert done.returncode == 0, done.stderr[-2000:]
    # the games are played, and every test is then taken as failed, so that nothing is exported
    # whatever 100 frames of training happened to learn
    played = export_policies.against_random
    monkeypatch.setattr(export_policies, "against_random", lambda *args, **kwargs: played(*args, **kwargs).assign(rejected=False))
    with pytest.raises(NoCheckpointBetterThanRandom, match=r"run .*runs.*selection\.csv") as failure:
        export_runs([tmp_path / "runs"], tmp_path / "policies", select="better-than-random", validation_episodes=20)
    (table,) = (tmp_path / "runs").rglob("selection.csv")
    assert len(failure.value.table) == 4 and table.read_text().startswith("role,")
    assert (table.parent / "selection.png").read_bytes().startswith(b"\x89PNG")
    assert not (tmp_path / "policies").exists()
    with pytest.raises(ValueError, match="select must be one of"):
        export_runs([tmp_path / "runs"], tmp_path / "policies", select="best")
