"""Link failures and team changes (tasks/disruptions.py) in the 3v3 pursuit-evasion game: off by
default, a dropped link is an out-of-range agent in both observations, agents out of play are
hidden, parked and never catch, and bad options fail with the value in the message."""

import pytest
import torch
import vmas

from benchmarl_gaingain.tasks.simple_tag_3v3 import SimpleTag3v3Scenario, teammate_flag_indices

N_ENVS, OTHERS = 64, 5
BLOCKS = slice(8, 33)  # the other agents' [rel pos, vel, flag] blocks


def make_env(num_envs=N_ENVS, **options):
    return vmas.make_env(scenario=SimpleTag3v3Scenario(), num_envs=num_envs, seed=0, **options)


def actions(env, step):
    generator = torch.Generator().manual_seed(step)
    return [torch.rand(env.num_envs, 2, generator=generator) * 2 - 1 for _ in env.agents]


def play(env, steps):
    """Observations [steps + 1, agents, envs, 33] and info positions under fixed random actions."""
    observations = [torch.stack(env.reset())]
    for step in range(steps):
        obs, _, _, _ = env.step(actions(env, step))
        observations.append(torch.stack(obs))
    return torch.stack(observations)


def blocks(obs):
    return obs[..., BLOCKS].unflatten(-1, (OTHERS, 5))


def positions(env):
    return torch.stack([agent.state.pos for agent in env.world.agents], dim=1)  # [envs, agents, 2]


def test_options_off_leave_the_game_unchanged():
    default = play(make_env(), 10)
    explicit = play(make_env(link_failure_probability=0.0, team_changes={}), 10)
    assert torch.equal(default, explicit)


def test_probability_one_hides_every_other_agent_but_not_the_obstacles():
    obs = play(make_env(link_failure_probability=1.0), 5)
    assert torch.equal(obs[..., BLOCKS], torch.zeros_like(obs[..., BLOCKS]))
    assert (obs[..., 4:8] != 0).all()


def test_a_dropped_link_is_an_out_of_range_agent_in_both_observations():
    env = make_env(link_failure_probability=0.3)
    obs = play(env, 20)  # [T, agents, envs, 33]
    flags = blocks(obs)[..., 4]  # [T, agents, envs, others]
    world = env.world.agents
    hidden_in_range = 0
    for i in range(len(world)):
        for slot, j in enumerate(k for k in range(len(world)) if k != i):
            back = [k for k in range(len(world)) if k != j].index(i)
            assert torch.equal(flags[:, i, :, slot], flags[:, j, :, back])  # one draw per pair
    # Only the final positions are at hand: check that step's range against its flags.
    relative = positions(env).unsqueeze(1) - positions(env).unsqueeze(2)  # [envs, i, j, 2]
    in_range = torch.linalg.vector_norm(relative, dim=-1) <= 1.0
    for i in range(len(world)):
        others = [k for k in range(len(world)) if k != i]
        seen = flags[-1, i].bool()  # [envs, others]
        assert not (seen & ~in_range[:, i, others]).any()  # flags only within range
        hidden = ~seen & in_range[:, i, others]
        hidden_in_range += hidden.sum().item()
        block = blocks(obs)[-1, i]  # [envs, others, 5]
        assert torch.equal(block[hidden], torch.zeros_like(block[hidden]))
    pairs_in_range = sum(in_range[:, i, [k for k in range(6) if k != i]].sum().item() for i in range(6))
    assert 0.15 < hidden_in_range / pairs_in_range < 0.45  # about p = 0.3 of the links in range


def test_the_same_seed_draws_the_same_failures_whatever_the_actions():
    def failures(sign):
        env = make_env(link_failure_probability=0.5)  # VMAS seeds its own generator here
        drawn = []
        for step in range(5):
            env.step([sign * a for a in actions(env, step)])
            drawn.append(env.scenario.disruptions.link_up.clone())
        return torch.stack(drawn), torch.stack(env.scenario.observation(env.world.agents[0]).unbind())

    (links, obs), (mirrored_links, mirrored_obs) = failures(1.0), failures(-1.0)
    assert torch.equal(links, mirrored_links)
    assert not torch.equal(obs, mirrored_obs)  # the games did differ
    assert not links.all()


def test_team_changes_park_agents_out_of_play_and_bring_them_back():
    env = make_env(team_changes={"pursuer": [[0, 1], [3, 3]], "evader": [[2, 2]]})
    obs = play(env, 0)
    spawn = env.scenario.disruptions.spawn.clone()
    parked = positions(env)[:, 1:3]
    assert (parked[..., 0] > 4).all()  # pursuer_1 and pursuer_2 outside the arena
    trajectory = [positions(env)]
    for step in range(5):
        obs, _, _, _ = env.step(actions(env, step))
        trajectory.append(positions(env))
        flags = blocks(torch.stack(obs))[..., 4]  # [agents, envs, others]
        # Pursuer_0 sees pursuer_1, pursuer_2 (slots 0, 1) only once they are back, evader_2 (slot 4) never after step 2.
        assert not flags[0, :, :2].any() or step + 1 >= 3
        if step + 1 >= 2:
            assert not flags[0, :, 4].any() and not flags[5].any()  # evader_2 hidden and blind
        if step + 1 < 3:
            assert not flags[1:3].any()  # parked pursuers see no one
    trajectory = torch.stack(trajectory)  # [T, envs, agents, 2]
    assert torch.equal(trajectory[:3, :, 1:3], parked.expand(3, -1, -1, -1))  # do not move while parked
    assert torch.equal(trajectory[3, :, 1:3], spawn[:, 1:3])  # back where they spawned, at rest
    assert (trajectory[3:, :, 1:3].abs() <= 1.0).all()
    assert (trajectory[3:, :, 5, 0] > 4).all()  # evader_2 parked from step 2 on


def test_agents_out_of_play_never_catch_or_get_caught():
    env = make_env(num_envs=1, team_changes={"pursuer": [[0, 2]]}, shape_agent_rew=False, shape_adversary_rew=False)
    env.reset()
    pursuer_1, pursuer_2, evader_0 = env.world.agents[1], env.world.agents[2], env.world.agents[3]
    pursuer_1.set_pos(torch.tensor([[0.0, 0.0]]), batch_index=None)
    evader_0.set_pos(torch.tensor([[0.1, 0.0]]), batch_index=None)
    assert env.scenario.is_collision(pursuer_1, evader_0).all()  # in play: a catch
    pursuer_2.state.pos = torch.tensor([[0.1, 0.05]])  # pretend the parked pursuer were at the evader
    assert not env.scenario.is_collision(pursuer_2, evader_0).any()
    rewards = {a.name: env.scenario.reward(a)[0].item() for a in env.world.agents}
    assert rewards["evader_0"] == -10.0  # caught once (by pursuer_1), not twice


def test_no_pursuer_in_play_means_no_catch():
    env = make_env(team_changes={"pursuer": [[0, 0]]}, shape_agent_rew=False, shape_adversary_rew=False)
    env.reset()
    total = torch.zeros(N_ENVS)
    for step in range(10):
        _, rewards, _, _ = env.step(actions(env, step))
        total += torch.stack(rewards).abs().sum(0)
    assert torch.equal(total, torch.zeros(N_ENVS))


def test_reset_of_one_environment_restarts_its_schedule():
    env = make_env(num_envs=2, team_changes={"evader": [[0, 3], [2, 1]]})
    env.reset()
    for step in range(3):
        env.step(actions(env, step))
    assert not env.scenario.disruptions.active[:, 4:].any()
    env.reset_at(0)
    assert env.scenario.disruptions.active[0].all() and not env.scenario.disruptions.active[1, 4:].any()
    assert env.scenario.disruptions.step.tolist() == [0, 3]


def test_teammate_flag_indices_point_at_the_teammates_flags():
    assert teammate_flag_indices("pursuer") == [12, 17]
    assert teammate_flag_indices("evader") == [27, 32]
    env = make_env(num_envs=4)
    obs = torch.stack(env.reset())
    for agent, group in ((0, "pursuer"), (4, "evader")):
        indices = teammate_flag_indices(group)
        assert set(obs[agent][:, indices].unique().tolist()) <= {0.0, 1.0}


@pytest.mark.parametrize(
    "options, message",
    [
        (dict(link_failure_probability=1.5), r"link_failure_probability must be a number in \[0, 1\], got 1.5"),
        (dict(link_failure_probability="0.1"), "link_failure_probability"),
        (dict(team_changes={"hunter": [[0, 1]]}), "names team 'hunter'"),
        (dict(team_changes={"pursuer": [[0, 4]]}), r"n_active must be in \[0, 3\]"),
        (dict(team_changes={"pursuer": [[10, 2], [5, 3]]}), "steps must increase"),
        (dict(team_changes={"pursuer": [[-1, 2]]}), "step must be >= 0"),
        (dict(team_changes={"pursuer": [[0, 2.5]]}), "expected a pair of ints"),
        (dict(team_changes={"pursuer": [3]}), "expected a pair of ints"),
        (dict(team_changes=[["pursuer", 0, 2]]), "team_changes must map a team"),
    ],
)
def test_bad_options_name_the_value(options, message):
    with pytest.raises(ValueError, match=message):
        make_env(num_envs=1, **options)
