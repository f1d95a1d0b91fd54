"""Batched games between exported policies and the paired comparison on them."""

import pytest
import torch
from benchmarl.algorithms import MappoConfig
from benchmarl.models import MlpConfig

from benchmarl_gaingain.evaluation import compare, play
from benchmarl_gaingain.models import AttentionGainConfig
from benchmarl_gaingain.policy_io import export_group_policies, load_group_policy
from test_plugin import tiny_simple_tag_run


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


def test_role_mismatch_names_the_file(policies):
    ours = policies["attention_gain"]
    with pytest.raises(ValueError, match="the pursuer of task 'vmas/simple_tag' is group 'adversary'"):
        play(ours["agent"], ours["agent"], episodes=2, seed=0)
