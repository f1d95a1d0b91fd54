"""The 3 v 3 pursuit-evasion game: groups, the documented observation layout on a hand-placed
configuration, the catch radius, per-step positions in ``info`` and the BenchMARL task."""

import pytest
import torch
import vmas
from benchmarl.environments.common import _type_check_task_config
from vmas.scenarios.mpe.simple_tag import Scenario as SimpleTagScenario

from benchmarl_gaingain.tasks.simple_tag_3v3 import SimpleTag3v3Scenario, SimpleTag3v3Task

OBS_SIZE = 4 + 2 * 2 + 5 * 5


@pytest.fixture(scope="module")
def task():
    with pytest.warns(UserWarning, match="TaskConfig python dataclass not found"):
        return SimpleTag3v3Task.SIMPLE_TAG_3V3.get_from_yaml()


def vmas_env(num_envs=1, **options):
    return vmas.make_env(scenario=SimpleTag3v3Scenario(), num_envs=num_envs, seed=0, **options)


def place(env, positions, velocities=None):
    """Puts every named entity at its (x, y) in all envs; unnamed agents far in a corner."""
    velocities = velocities or {}
    for entity in env.world.agents + env.world.landmarks:
        pos = positions.get(entity.name, (-0.9, -0.9))
        entity.set_pos(torch.tensor([pos] * env.num_envs), batch_index=None)
        if entity in env.world.agents:
            vel = velocities.get(entity.name, (0.0, 0.0))
            entity.set_vel(torch.tensor([vel] * env.num_envs), batch_index=None)


def agent(env, name):
    return next(a for a in env.world.agents if a.name == name)


def test_groups_are_pursuer_and_evader_with_three_agents_each(task):
    env = task.get_env_fun(num_envs=2, continuous_actions=True, seed=0, device="cpu")()
    assert task.group_map(env) == {
        "pursuer": ["pursuer_0", "pursuer_1", "pursuer_2"],
        "evader": ["evader_0", "evader_1", "evader_2"],
    }
    spec = task.observation_spec(env)
    for group in ("pursuer", "evader"):
        assert spec[group, "observation"].shape == (3, OBS_SIZE)
    assert task.max_steps(env) == 100


def test_yaml_matches_the_paper_game(task):
    config = task.config
    assert (config["num_pursuers"], config["num_evaders"], config["num_obstacles"]) == (3, 3, 2)
    assert config["obstacle_radius"] == 0.2 and config["bound"] == 1.0
    assert config["observation_radius"] == 1.0 and config["catch_radius"] == 0.125
    env = vmas_env(**{k: v for k, v in config.items() if k != "max_steps"})
    assert [lm.shape.radius for lm in env.world.landmarks] == [0.2, 0.2]
    assert env.world.x_semidim == env.world.y_semidim == 1.0


def test_non_vmas_environment_name_only_warns_in_the_type_check():
    config = {"max_steps": 100, "catch_radius": 0.125}
    with pytest.warns(UserWarning, match="TaskConfig python dataclass not found"):
        assert _type_check_task_config("gaingain", "simple_tag_3v3", config) == config


def test_pursuer_observation_layout_on_a_hand_placed_configuration():
    env = vmas_env()
    env.reset()
    place(
        env,
        {
            "pursuer_0": (0.0, 0.0),
            "pursuer_1": (0.3, 0.4),  # 0.5 m away, visible, velocity not observed
            "pursuer_2": (1.0, 0.0),  # exactly at the radius: visible
            "evader_0": (0.9, 0.0),  # 0.9 m away, visible with its velocity
            "evader_1": (0.0, 1.1),  # 1.1 m away: zeroed, flag 0
            "evader_2": (-0.6, -0.2),
            "obstacle_0": (0.5, -0.5),
            "obstacle_1": (-0.25, 0.75),
        },
        {"pursuer_0": (0.25, -0.5), "pursuer_1": (0.5, 0.5), "evader_0": (0.125, -0.25),
         "evader_1": (1.0, 1.0), "evader_2": (-0.75, 0.0)},
    )
    obs = env.scenario.observation(agent(env, "pursuer_0"))[0]
    expected = torch.tensor(
        [0.25, -0.5, 0.0, 0.0,  # own vel, own pos
         0.5, -0.5, -0.25, 0.75,  # obstacles relative to the agent
         0.3, 0.4, 0.0, 0.0, 1.0,  # pursuer_1: velocity not observed
         1.0, 0.0, 0.0, 0.0, 1.0,  # pursuer_2
         0.9, 0.0, 0.125, -0.25, 1.0,  # evader_0
         0.0, 0.0, 0.0, 0.0, 0.0,  # evader_1 beyond 1 m
         -0.6, -0.2, -0.75, 0.0, 1.0]  # evader_2
    )
    assert obs.shape == (OBS_SIZE,)
    torch.testing.assert_close(obs, expected)
    assert torch.equal(obs[23:28], torch.zeros(5))


def test_evader_observation_lists_pursuers_then_the_other_evaders():
    env = vmas_env()
    env.reset()
    place(
        env,
        {"evader_1": (0.0, 0.0), "pursuer_0": (0.1, 0.0), "pursuer_2": (0.0, -0.2), "evader_0": (0.0, 0.5),
         "evader_2": (0.7, 0.8)},  # evader_2 is 1.063 m away
        {"pursuer_0": (1.0, 0.0), "evader_0": (0.0, 0.5), "evader_2": (0.5, 0.5)},
    )
    obs = env.scenario.observation(agent(env, "evader_1"))[0]
    blocks = obs[8:].view(5, 5)  # pursuer_0, pursuer_1, pursuer_2, evader_0, evader_2
    torch.testing.assert_close(blocks[0], torch.tensor([0.1, 0.0, 0.0, 0.0, 1.0]))
    torch.testing.assert_close(blocks[1], torch.zeros(5))  # pursuer_1 in the far corner
    torch.testing.assert_close(blocks[2], torch.tensor([0.0, -0.2, 0.0, 0.0, 1.0]))
    torch.testing.assert_close(blocks[3], torch.tensor([0.0, 0.5, 0.0, 0.5, 1.0]))
    torch.testing.assert_close(blocks[4], torch.zeros(5))


def test_a_catch_is_a_distance_of_at_most_the_catch_radius():
    env = vmas_env(shape_agent_rew=False, shape_adversary_rew=False)
    env.reset()
    place(
        env,
        {"pursuer_0": (0.0, 0.0), "evader_0": (0.125, 0.0),  # exactly 0.125 m: caught
         "pursuer_1": (0.5, 0.5), "evader_1": (0.5, 0.626),  # 0.126 m: not caught
         "pursuer_2": (0.9, -0.9), "evader_2": (-0.9, 0.9)},
    )
    pursuer, evader = agent(env, "pursuer_0"), agent(env, "evader_0")
    assert env.scenario.is_collision(pursuer, evader).all()
    # simple_tag's own test, distance < 0.075 + 0.05, misses a catch at exactly 0.125 m.
    assert not SimpleTagScenario.is_collision(env.scenario, pursuer, evader).any()
    rewards = {a.name: env.scenario.reward(a)[0].item() for a in env.world.agents}
    # VMAS's catch rewards: +10 per catch shared by the pursuers, -10 to the caught evader.
    assert rewards == {"pursuer_0": 10.0, "pursuer_1": 10.0, "pursuer_2": 10.0,
                       "evader_0": -10.0, "evader_1": 0.0, "evader_2": 0.0}


def test_batched_envs_differ_and_info_holds_every_agents_position(task):
    env = task.get_env_fun(num_envs=4, continuous_actions=True, seed=0, device="cpu")()
    rollout = env.rollout(5)
    for group in ("pursuer", "evader"):
        obs = rollout["next", group, "observation"]
        pos = rollout["next", group, "info", "pos"]
        assert pos.shape == (4, 5, 3, 2)
        assert torch.equal(pos, obs[..., 2:4])  # own absolute position, step by step
        assert not torch.equal(pos[:, 1:], pos[:, :-1])
        for i in range(1, 4):
            assert not torch.allclose(obs[0], obs[i])


def test_episode_times_out_after_max_steps(task):
    env = task.get_env_fun(num_envs=2, continuous_actions=True, seed=0, device="cpu")()
    rollout = env.rollout(100, break_when_any_done=False)
    done = rollout["next", "done"].squeeze(-1)
    assert not done[:, :99].any() and done[:, 99].all()


def test_observation_options_of_simple_tag_are_rejected():
    with pytest.raises(ValueError, match="observe_same_team"):
        vmas_env(observe_same_team=False)


def test_the_sweep_anneals_exploration_on_the_papers_schedule_whatever_the_budget():
    from benchmarl.hydra_config import load_experiment_config_from_hydra
    from hydra import compose, initialize_config_module

    for budget in (180_000, 600_000):
        overrides = ["+sweep=simple_tag_3v3", "algorithm=maddpg", "model=attention_gain", f"experiment.max_n_frames={budget}"]
        with initialize_config_module(config_module="benchmarl.conf", version_base=None):
            cfg = compose(config_name="config", overrides=overrides)
        config = load_experiment_config_from_hydra(cfg.experiment)
        # BenchMARL's default would anneal over budget / 3 frames (17x faster than the 3e6-frame
        # protocol at 180 000)
        assert config.get_exploration_anneal_frames(on_policy=False) == 3_000_000 // 3, budget
        # each batch is one whole episode in every environment, off- and on-policy alike
        for on_policy in (True, False):
            envs, frames = config.n_envs_per_worker(on_policy), config.collected_frames_per_batch(on_policy)
            assert frames == envs * cfg.task.max_steps, (budget, on_policy)
