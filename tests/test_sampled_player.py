"""The sampled reference player (``policy_io.sampled_like``): a trained policy's own stochastic actions."""

from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from benchmarl_gaingain.evaluation import compare_role, exploration_scales, play_role, rollout_steps
from benchmarl_gaingain.policy_io import load_group_policy, sampled_like

POLICIES = Path(__file__).resolve().parents[1] / "policies"
ROLES = ("pursuer", "evader")


def load(algorithm, architecture, scratch):
    return {role: load_group_policy(POLICIES / algorithm / architecture / f"{role}.pt", scratch=scratch) for role in ROLES}


@pytest.fixture(scope="module")
def gnn(tmp_path_factory):
    return load("mappo", "radius_gnn", tmp_path_factory.mktemp("scratch"))


def deterministic_actions(player, observation):
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        return player.policy(observation.clone())[player.group, "action"]


def test_samples_replay_from_the_seed_differ_from_the_deterministic_action_and_leave_the_global_stream(gnn):
    evader = gnn["evader"]
    torch.manual_seed(0)
    observation = TensorDict({"evader": evader.experiment.observation_spec["evader"].rand((32,))}, batch_size=[32])
    player = sampled_like(evader, seed=7)
    assert (player.model_name, player.frames, player.group) == ("sampled radius_gnn", evader.frames, "evader")
    before = torch.get_rng_state()
    first = [deterministic_actions(player, observation) for _ in range(3)]  # sampled although deterministic is set
    assert torch.equal(before, torch.get_rng_state())
    player.policy.restart()
    assert all(torch.equal(a, b) for a, b in zip(first, [deterministic_actions(player, observation) for _ in range(3)]))
    assert not torch.equal(first[0], first[1])  # a new draw every call
    assert not torch.equal(first[0], deterministic_actions(sampled_like(evader, seed=8), observation))
    assert not torch.allclose(first[0], deterministic_actions(evader, observation))


def test_sampled_evaders_play_other_games_than_their_mean_action_and_restart_every_game(gnn):
    # the paired tests play the mean action; the sampled player is the policy as it acts in training
    pursuers = [gnn["pursuer"]]
    deterministic = play_role(gnn["evader"], pursuers, "evader", episodes=50, seed=0)
    sampled = play_role(sampled_like(gnn["evader"], seed=1), pursuers, "evader", episodes=50, seed=0)
    assert deterministic.shape == sampled.shape == (50,)
    assert not torch.equal(deterministic, sampled)
    # one player on both sides: every episode ties only if each game restarts its samples
    player = sampled_like(gnn["evader"], 1)
    same = compare_role(player, player, pursuers, "evader", episodes=16)
    assert same.result.ties == 16


def test_a_maddpg_actor_samples_with_its_exploration_noise(tmp_path):
    maddpg = load_group_policy(POLICIES / "maddpg" / "mlp" / "pursuer.pt", scratch=tmp_path)
    torch.manual_seed(0)
    observation = TensorDict({"pursuer": maddpg.experiment.observation_spec["pursuer"].rand((32,))}, batch_size=[32])
    noisy = deterministic_actions(sampled_like(maddpg, seed=0), observation)
    assert not torch.allclose(noisy, deterministic_actions(maddpg, observation))


def test_exploration_scales_are_the_policys_own_over_the_deterministic_game(gnn, tmp_path):
    evader, pursuer = gnn["evader"], gnn["pursuer"]
    scales = exploration_scales(evader, [pursuer], episodes=4, seed=3)
    assert scales.numel() == 4 * 100 * 3 * 2 and (scales > 0).all()  # episodes x steps x agents x actions
    # the evaders' distribution at the observations of that very game, recomputed
    played = rollout_steps([pursuer, evader], episodes=4, seed=3)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        again = evader.policy(played.select("evader").clone())["evader", "scale"]
    assert torch.allclose(scales, again.flatten())
    assert not torch.equal(scales, exploration_scales(pursuer, [evader], episodes=4, seed=3))
    maddpg = load("maddpg", "mlp", tmp_path)
    assert exploration_scales(maddpg["pursuer"], [maddpg["evader"]], episodes=2, seed=0) is None
