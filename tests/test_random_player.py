"""The uniformly random reference player (``policy_io.random_like``) of the paired tests."""

from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical

from benchmarl_gaingain.evaluation import compare_role, play_role
from benchmarl_gaingain.policy_io import UniformRandomActions, load_group_policy, random_like

POLICIES = Path(__file__).resolve().parents[1] / "policies" / "mappo" / "attention_gain"


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    scratch = tmp_path_factory.mktemp("scratch")
    return {role: load_group_policy(POLICIES / f"{role}.pt", scratch=scratch) for role in ("pursuer", "evader")}


def actions(player, steps: int, envs: int = 64) -> torch.Tensor:
    """[steps, envs, agents, actions] drawn by ``player`` on empty per-step tensordicts."""
    group, = {key[0] for key in player.policy.out_keys}
    return torch.stack([player.policy(TensorDict(batch_size=[envs]))[group, "action"] for _ in range(steps)])


def test_actions_fill_uneven_bounds_per_environment_and_agent():
    low, high = torch.tensor([[0.0, -2.0]] * 3), torch.tensor([[0.5, 3.0]] * 3)
    module = UniformRandomActions("team", Bounded(low, high, shape=(3, 2)), seed=0)
    drawn = module(TensorDict(batch_size=[4000]))["team", "action"]
    assert drawn.shape == (4000, 3, 2)
    assert (drawn >= low).all() and (drawn <= high).all()
    # uniform: the mean sits mid-range and the draws reach both ends of every dimension
    assert torch.allclose(drawn.mean(dim=(0, 1)), (low[0] + high[0]) / 2, atol=0.05)
    assert torch.allclose(drawn.amin(dim=(0, 1)), low[0], atol=0.01)
    assert torch.allclose(drawn.amax(dim=(0, 1)), high[0], atol=0.01)


def test_player_carries_the_group_and_stays_in_its_action_bounds(trained):
    player = random_like(trained["pursuer"], seed=3)
    assert (player.group, player.task_name, player.model_name, player.frames) == ("pursuer", "gaingain/simple_tag_3v3", "random", 0)
    assert player.task_config == trained["pursuer"].task_config
    spec = trained["pursuer"].experiment.action_spec["pursuer", "action"]
    drawn = actions(player, steps=5)
    assert drawn.shape == (5, 64, *spec.shape)
    assert (drawn >= spec.space.low).all() and (drawn <= spec.space.high).all()


def test_one_seed_replays_the_same_actions_that_vary_across_steps(trained):
    first = actions(random_like(trained["evader"], seed=7), steps=4)
    assert torch.equal(first, actions(random_like(trained["evader"], seed=7), steps=4))
    assert not torch.equal(first, actions(random_like(trained["evader"], seed=8), steps=4))
    assert all(not torch.allclose(first[k], first[k + 1]) for k in range(3))  # a new draw every step


def test_draws_leave_the_global_generator_alone(trained):
    # the caller's (and so any other player's) random stream is the same with or without this player
    before = torch.get_rng_state()
    actions(random_like(trained["pursuer"], seed=0), steps=3)
    assert torch.equal(before, torch.get_rng_state())


def test_random_games_are_reproducible_and_lose_to_the_trained_pursuer(trained):
    evader = [trained["evader"]]
    random_catches = play_role(random_like(trained["pursuer"], seed=1), evader, "pursuer", episodes=16, seed=0)
    assert torch.equal(random_catches, play_role(random_like(trained["pursuer"], seed=1), evader, "pursuer", episodes=16, seed=0))
    trained_catches = play_role(trained["pursuer"], evader, "pursuer", episodes=16, seed=0)
    assert trained_catches.float().mean() > random_catches.float().mean()


def test_a_random_opponent_replays_its_actions_for_both_sides_of_a_comparison(trained):
    # the same pursuer on both sides: every episode ties only if the random evaders act the same in both games
    evaders = [random_like(trained["evader"], seed=5)]
    same = compare_role(trained["pursuer"], trained["pursuer"], evaders, "pursuer", episodes=32, seed=0)
    assert (same.result.wins, same.result.losses, same.result.ties) == (0, 0, 32)
    catches = play_role(trained["pursuer"], evaders, "pursuer", episodes=32, seed=0)
    assert catches.sum() > 0  # the evaders do get caught, so the ties are not all 0-0 by default


def test_unbounded_actions_are_refused_by_name():
    with pytest.raises(ValueError, match="group 'team' needs a bounded action spec .* got Categorical"):
        UniformRandomActions("team", Categorical(5), seed=0)
