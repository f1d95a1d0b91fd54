"""The distributed LQR game as a VMAS scenario and BenchMARL task (``tasks/lqr_game.py``)."""

import json
import math
import re
import subprocess
import sys

import numpy as np
import pytest
import torch
from benchmarl.environments import task_config_registry
from torchrl.envs import Compose, TransformedEnv

from benchmarl_gaingain.baselines.lqr import solve_finite_horizon_lqr
from benchmarl_gaingain.experiments.lqr import ModelPolicy
from benchmarl_gaingain.experiments.lqr_model_based import time_varying_linear_policy
from benchmarl_gaingain.models.attention_gain import AttentionGain
from benchmarl_gaingain.plugin import register
from benchmarl_gaingain.tasks import lqr_game as lqr_game_module
from benchmarl_gaingain.tasks.lqr_game import game_instance
from benchmarl_gaingain.tasks.registry import GainGainTask, STATE
from test_plugin import run_and_assert_every_group_trained

N_ENVS = 64
HORIZON = 30


def make_env(n_envs=N_ENVS, seed=0, **options):
    task = GainGainTask.LQR_GAME.get_from_yaml()
    task.config.update(options)
    env = task.get_env_fun(num_envs=n_envs, continuous_actions=True, seed=seed, device="cpu")()
    return TransformedEnv(env, Compose(*task.get_env_transforms(env)))


def scenario_of(env):
    return env.base_env._env.scenario


def random_actions(env, scale, generator):
    spec = env.full_action_spec["agents", "action"]
    return (scale * torch.randn(spec.shape, generator=generator)).float()


def play(env, scale=0.1, seed=0):
    """One episode under random actions; yields (x(k) float64, u(k) float64, next tensordict, scenario)."""
    generator = torch.Generator().manual_seed(seed)
    td = env.reset()
    scenario = scenario_of(env)
    for _ in range(HORIZON):
        x = scenario.state.clone()
        td["agents", "action"] = random_actions(env, scale, generator)
        td = env.step(td)
        yield x, td["agents", "action"][..., 0].double(), td["next"], scenario
        td = td["next"]


def test_dynamics_follow_x_plus_b_u_plus_bounded_noise():
    env = make_env()
    instance = scenario_of(env).instance
    b = np.diag(instance.input_matrix)
    initial = env.reset()["agents", "observation", "own_state"][..., 0]
    assert initial.abs().max() <= instance.initial_state_bound
    noises = []
    for x, u, _, scenario in play(env):
        noises.append((scenario.state - x - torch.tensor(b) * u).numpy())
    noises = np.stack(noises)  # [K, envs, N]
    assert np.abs(noises).max() <= instance.noise_bound
    # noise is really there and independent per agent, env and step
    assert noises.std() > 0.4 * instance.noise_bound
    assert len(np.unique(noises.round(12))) == noises.size


def test_observations_are_the_game_state():
    env = make_env()
    for _, _, next_td, scenario in play(env):
        np.testing.assert_array_equal(
            next_td["agents", "observation", "own_state"][..., 0].numpy(), scenario.state.float().numpy()
        )
        state = next_td[STATE]
        np.testing.assert_allclose(state[:, :-1].numpy(), scenario.state.float().numpy())
        np.testing.assert_allclose(state[:, -1].numpy(), scenario.time.numpy() / HORIZON)


def test_the_critic_state_holds_the_states_over_critic_state_scale():
    """The global state (the critics' input) is [x / critic_state_scale, k / K]; the agents'
    observations are the states as they are."""
    env = make_env(critic_state_scale=0.1)
    for _, _, next_td, scenario in play(env):
        np.testing.assert_array_equal(
            next_td["agents", "observation", "own_state"][..., 0].numpy(), scenario.state.float().numpy()
        )
        state = next_td[STATE]
        np.testing.assert_allclose(state[:, :-1].numpy(), scenario.state.float().numpy() / 0.1, rtol=1e-6)
        np.testing.assert_allclose(state[:, -1].numpy(), scenario.time.numpy() / HORIZON)


@pytest.mark.parametrize("scale", [0, -0.1, float("nan"), float("inf"), "0.1", True])
def test_a_bad_critic_state_scale_is_refused_by_name(scale):
    with pytest.raises(ValueError, match=re.escape(f"critic_state_scale={scale!r}: expected a positive finite number")):
        make_env(critic_state_scale=scale)


def test_rewards_sum_to_minus_the_stage_cost_of_the_instance_matrices():
    env = make_env()
    instance = scenario_of(env).instance
    for k, (x, u, next_td, scenario) in enumerate(play(env)):
        x, u = x.numpy(), u.numpy()
        cost = np.einsum("ei,ij,ej->e", x, instance.state_cost[k], x)
        cost += np.einsum("ei,ij,ej->e", u, instance.input_cost[k], u)
        if k == HORIZON - 1:
            x_final = scenario.state.numpy()
            cost += np.einsum("ei,ij,ej->e", x_final, instance.state_cost[HORIZON], x_final)
        rewards = next_td["agents", "reward"][..., 0].double().numpy()  # [envs, N]
        np.testing.assert_allclose(rewards.sum(-1), -cost, rtol=1e-5)
        np.testing.assert_allclose(rewards, np.broadcast_to(-cost[:, None] / instance.n_agents, rewards.shape), rtol=1e-5)
        info = next_td["agents", "info", "stage_cost"][..., 0].double().numpy()
        np.testing.assert_allclose(info, np.broadcast_to(cost[:, None], info.shape), rtol=1e-5)
        assert next_td["done"].all() == (k == HORIZON - 1)
        assert next_td["terminated"].all() == (k == HORIZON - 1)


def _cost_without(v, matrices, agent, block):
    """v^T A v with agent's block of v set to zero, per env."""
    kept = v.copy()
    kept[:, agent * block:(agent + 1) * block] = 0.0
    return np.einsum("ei,eij,ej->e", kept, matrices, kept)


@pytest.mark.parametrize("block", [1, 2])
def test_terms_involving_an_agent_are_the_cost_minus_the_cost_without_it(block):
    generator = torch.Generator().manual_seed(3)
    n_agents, batch = 4, 6
    v = torch.randn(batch, n_agents * block, generator=generator, dtype=torch.float64)
    a = torch.randn(batch, n_agents * block, n_agents * block, generator=generator, dtype=torch.float64)
    matrices = a + a.transpose(-1, -2)
    terms = lqr_game_module._terms_involving(v, matrices, n_agents).numpy()
    full = np.einsum("ei,eij,ej->e", v.numpy(), matrices.numpy(), v.numpy())
    for agent in range(n_agents):
        expected = full - _cost_without(v.numpy(), matrices.numpy(), agent, block)
        np.testing.assert_allclose(terms[:, agent], expected, rtol=1e-10, atol=1e-12)


def test_own_terms_rewards_are_the_terms_with_the_agents_state_or_action():
    scale = 10.0
    env = make_env(reward_split="own_terms", reward_scale=scale)
    instance = scenario_of(env).instance
    for k, (x, u, next_td, scenario) in enumerate(play(env)):
        x, u = x.numpy(), u.numpy()
        state_cost = np.broadcast_to(instance.state_cost[k], (x.shape[0], *instance.state_cost[k].shape))
        input_cost = np.broadcast_to(instance.input_cost[k], (u.shape[0], *instance.input_cost[k].shape))
        expected = np.stack([
            np.einsum("ei,eij,ej->e", x, state_cost, x) - _cost_without(x, state_cost, i, 1)
            + np.einsum("ei,eij,ej->e", u, input_cost, u) - _cost_without(u, input_cost, i, 1)
            for i in range(instance.n_agents)
        ], -1)
        if k == HORIZON - 1:
            x_final = scenario.state.numpy()
            terminal = np.broadcast_to(instance.state_cost[HORIZON], state_cost.shape)
            expected += np.stack([
                np.einsum("ei,eij,ej->e", x_final, terminal, x_final) - _cost_without(x_final, terminal, i, 1)
                for i in range(instance.n_agents)
            ], -1)
        rewards = next_td["agents", "reward"][..., 0].double().numpy()
        np.testing.assert_allclose(rewards, -scale * expected, rtol=1e-5, atol=1e-9)
        # the evaluation's team cost in info is unchanged by the split
        team = np.einsum("ei,eij,ej->e", x, state_cost, x) + np.einsum("ei,eij,ej->e", u, input_cost, u)
        if k == HORIZON - 1:
            team += np.einsum("ei,eij,ej->e", x_final, terminal, x_final)
        np.testing.assert_allclose(next_td["agents", "info", "stage_cost"][..., 0, 0].double().numpy(), team, rtol=1e-5)


def test_lqr_gains_played_in_the_env_cost_their_expectation():
    env = make_env(n_envs=4000)
    instance = scenario_of(env).instance
    solution = solve_finite_horizon_lqr(instance)
    rollout = env.rollout(HORIZON, ModelPolicy(time_varying_linear_policy(solution.gains), HORIZON, instance.n_agents))
    costs = rollout["next", "agents", "info", "stage_cost"][..., 0, 0].sum(-1).double()
    standard_error = costs.std() / len(costs) ** 0.5
    assert abs(costs.mean() - solution.expected_cost) < 4 * standard_error


def neighbours_in_slots(adjacency):
    """adjacency [..., N, N] -> what agent i's neighbour_mask must be: [..., N, N - 1]."""
    n = adjacency.shape[-1]
    others = np.array([[j for j in range(n) if j != i] for i in range(n)])
    return np.take_along_axis(adjacency, np.broadcast_to(others, adjacency.shape[:-1] + (n - 1,)), axis=-1)


def check_neighbour_observation(observation, expected_mask):
    mask = observation["neighbour_mask"].numpy()
    np.testing.assert_array_equal(mask, expected_mask.astype(np.float32))
    own = observation["own_state"][..., 0].numpy()  # [envs, N]
    others_states = neighbours_in_slots(np.broadcast_to(own[:, None, :], own.shape + own.shape[-1:]))
    np.testing.assert_array_equal(observation["neighbour_states"][..., 0].numpy(), np.where(mask > 0, others_states, 0.0))


def test_neighbour_masks_follow_the_known_graph_at_every_step():
    env = make_env()
    instance = scenario_of(env).instance
    initial = np.broadcast_to(neighbours_in_slots(instance.adjacency[0] > 0), (N_ENVS, 5, 4))
    check_neighbour_observation(env.reset()["agents", "observation"], initial)
    for k, (_, _, next_td, _) in enumerate(play(env)):
        expected = np.broadcast_to(neighbours_in_slots(instance.adjacency[k + 1] > 0), (N_ENVS, 5, 4))
        check_neighbour_observation(next_td["agents", "observation"], expected)


def test_neighbour_masks_follow_the_proximity_rule():
    env = make_env(graph="proximity")
    seen = []
    for _, _, next_td, _ in play(env, scale=0.3):
        own = next_td["agents", "observation", "own_state"][..., 0].double().numpy()
        close = np.abs(own[:, :, None] - own[:, None, :]) < 0.2
        check_neighbour_observation(next_td["agents", "observation"], neighbours_in_slots(close))
        seen.append(neighbours_in_slots(close))
    assert np.any(seen) and not np.all(seen)  # the actions spread the states: both cases occur


def numpy_graph_masked(matrix, graph, floor=0.2):
    """The proximity cost rule written independently: M (.) W, diagonal shifted up to the floor."""
    masked = matrix * graph
    smallest = np.linalg.eigvalsh(masked)[0]
    return masked + max(floor - smallest, 0.0) * np.eye(len(matrix))


def test_proximity_game_masks_its_cost_by_the_proximity_graph_of_the_state():
    env = make_env(n_envs=16, graph="proximity", initial_state_bound=0.5, reward_scale=10.0)
    instance = scenario_of(env).instance
    raw = game_instance(HORIZON, initial_state_bound=0.5, sparse_cost=False)
    np.testing.assert_array_equal(raw.adjacency, instance.adjacency)  # the same draws, unmasked
    assert not np.array_equal(raw.state_cost, instance.state_cost)
    sparse_seen = False
    for k, (x, u, next_td, scenario) in enumerate(play(env, scale=0.05)):
        x, u = x.numpy(), u.numpy()
        cost = np.zeros(len(x))
        for e in range(len(x)):
            graph = (np.abs(x[e][:, None] - x[e][None, :]) < 0.2).astype(float)
            sparse_seen |= not graph.all()
            cost[e] = x[e] @ numpy_graph_masked(raw.state_cost[k], graph) @ x[e]
            cost[e] += u[e] @ numpy_graph_masked(raw.input_cost[k], graph) @ u[e]
            if k == HORIZON - 1:
                final = scenario.state[e].numpy()
                final_graph = (np.abs(final[:, None] - final[None, :]) < 0.2).astype(float)
                cost[e] += final @ numpy_graph_masked(raw.state_cost[HORIZON], final_graph) @ final
        info = next_td["agents", "info", "stage_cost"][..., 0, 0].double().numpy()
        np.testing.assert_allclose(info, cost, rtol=1e-5)
        rewards = next_td["agents", "reward"][..., 0].double().numpy()
        np.testing.assert_allclose(rewards.sum(-1), -10.0 * cost, rtol=1e-5)
    assert sparse_seen
    assert env.reset()["agents", "observation", "own_state"].abs().max() <= 0.5


def test_observe_time_gives_each_agent_k_over_K():
    env = make_env(observe_time=True)
    assert "own_features" not in make_env(n_envs=2).reset()["agents", "observation"].keys()
    np.testing.assert_array_equal(env.reset()["agents", "observation", "own_features"].numpy(), 0.0)
    for k, (_, _, next_td, _) in enumerate(play(env)):
        features = next_td["agents", "observation", "own_features"]
        assert features.shape == (N_ENVS, 5, 1)
        np.testing.assert_allclose(features.numpy(), (k + 1) / HORIZON)


def test_the_envs_of_a_batch_play_different_episodes():
    env = make_env(n_envs=8)
    initial = env.reset()["agents", "observation", "own_state"][..., 0]
    assert len(torch.unique(initial)) == initial.numel()
    zero = torch.zeros(env.full_action_spec["agents", "action"].shape)
    rollout = env.rollout(HORIZON, lambda td: td.set(("agents", "action"), zero))
    noise = rollout["next", "agents", "observation", "own_state"].diff(dim=1)  # u = 0: only w moves x
    assert len(torch.unique(noise)) > 0.99 * noise.numel()


def test_bad_options_are_refused_by_name():
    with pytest.raises(ValueError, match="graph"):
        make_env(graph="ring")
    with pytest.raises(TypeError, match="n_agent"):
        make_env(n_agent=5)
    for option, value in (("initial_state_bound", 0.0), ("reward_scale", -1.0), ("proximity_radius", True)):
        with pytest.raises(ValueError, match=f"lqr_game {option}={value!r}: expected a number > 0"):
            make_env(**{option: value})
    with pytest.raises(ValueError, match="observe_time='yes': expected true or false"):
        make_env(observe_time="yes")
    with pytest.raises(ValueError, match=r"reward_split='mine': expected one of \['team', 'own_terms'\]"):
        make_env(reward_split="mine")


def test_instance_is_the_one_the_experiment_builds():
    from benchmarl_gaingain.experiments import lqr

    instance = scenario_of(make_env(n_envs=1)).instance
    reference = lqr.game_model(lqr.lqr_task("known")).instance  # what the experiment's references solve
    for field in ("state_cost", "input_cost", "input_matrix", "adjacency"):
        np.testing.assert_array_equal(getattr(instance, field), getattr(reference, field), err_msg=field)


def test_task_composes_through_hydra_and_a_tiny_mappo_run_completes(tmp_path):
    from benchmarl.hydra_config import load_experiment_from_hydra
    from hydra import compose, initialize_config_module

    register()
    assert task_config_registry["gaingain/lqr_game"] is GainGainTask.LQR_GAME
    tiny = dict(
        max_n_iters=1, max_n_frames=None, on_policy_collected_frames_per_batch=60,
        on_policy_n_envs_per_worker=2, on_policy_n_minibatch_iters=1, on_policy_minibatch_size=60,
        evaluation=False, loggers=[], create_json=False, checkpoint_at_end=False, save_folder=str(tmp_path),
    )
    overrides = ["algorithm=mappo", "model=attention_gain", "task=gaingain/lqr_game"]
    overrides += [f"experiment.{key}={json.dumps(value)}" for key, value in tiny.items()]
    with initialize_config_module(config_module="benchmarl.conf", version_base=None):
        cfg = compose(config_name="config", overrides=overrides, return_hydra_config=True)
    assert cfg.task.max_steps == HORIZON and cfg.task.graph == "known"
    experiment = load_experiment_from_hydra(cfg, task_name="gaingain/lqr_game")
    actors = [m for m in experiment.policy.modules() if isinstance(m, AttentionGain)]
    assert actors and all(actor.layout.name == "structured" for actor in actors)
    run_and_assert_every_group_trained(experiment)


def test_quick_experiment_writes_its_three_files(tmp_path):
    out = tmp_path / "lqr"
    subprocess.run(
        [sys.executable, "-m", "benchmarl_gaingain.experiments.lqr", "--quick", "--out", str(out)],
        check=True, timeout=300, capture_output=True,
    )
    curves = (out / "curves.csv").read_text().splitlines()
    assert curves[0] == "method,game,iteration,episodes,cost,seed"
    assert {line.split(",")[0] for line in curves[1:]} == {
        "centralized_lqr", "zeroth_order", "ours_known", "ours_known_time", "ours_proximity", "backprop", "reinforce"
    }
    summary = json.loads((out / "summary.json").read_text())
    rows = {row["name"]: row for row in summary["table"]}
    assert rows["centralized_lqr"]["gap_to_centralized"] == 0.0
    assert rows["ours_known"]["reference"] == "time_invariant_masked"
    assert rows["ours_proximity"]["reference"] == "proximity_oracle"
    assert rows["time_invariant_masked"]["exact_cost"] > rows["time_varying_masked"]["exact_cost"]
    budgets = {rows[name]["training_episodes"] for name in ("zeroth_order", "ours_known", "ours_proximity", "reinforce")}
    assert budgets == {summary["settings"]["episode_budget"]}
    assert summary["versions"]["benchmarl"]
    assert (out / "table.csv").read_text().startswith("name,label,kind,game")
    assert (out / "cost_vs_episodes.png").stat().st_size > 0


def test_the_figure_has_a_panel_only_for_the_games_that_were_played(tmp_path):
    import matplotlib.image

    out = tmp_path / "lqr"
    subprocess.run(
        [sys.executable, "-m", "benchmarl_gaingain.experiments.lqr", "--quick", "--methods", "centralized_lqr",
         "--out", str(out)],
        check=True, timeout=300, capture_output=True,
    )
    height, width = matplotlib.image.imread(out / "cost_vs_episodes.png").shape[:2]
    assert (width, height) == (900, 720), "one 6 x 4.8 in panel at 150 dpi: the known game's"


@pytest.mark.parametrize("width, features", [(None, 1), (8, 8)])
def test_the_experiment_builds_ours_with_its_gain_layer_width(width, features, tmp_path):
    """Settings.gain_layer_width sets the features of the actor's last attention layer (None:
    U X = 1 in this game), whose output stays one 1 x 1 gain per token."""
    import dataclasses

    from benchmarl_gaingain.experiments import lqr

    settings = dataclasses.replace(lqr.SETTINGS["quick"], gain_layer_width=width)
    task = lqr.lqr_task("known", reward_scale=settings.reward_scale)
    experiment = lqr.mappo_experiment(task, settings, 0, str(tmp_path))
    actor = next(m for m in experiment.policy.modules() if isinstance(m, AttentionGain))
    last = actor.gain_net.layers[-1]
    assert last.query_key_value.weight.shape[-1] == 3 * features
    assert last.output.weight.shape[-2:] == (features, 1)


@pytest.mark.parametrize("learn_scale", [True, False])
def test_ours_records_its_exploration_scale_and_can_hold_it_fixed(learn_scale):
    """Settings.learn_scale=False keeps the scale at scale_mapping's value at 0 (0.005 here) in
    every batch; learned, it starts there and moves."""
    import dataclasses

    from benchmarl_gaingain.experiments import lqr

    settings = dataclasses.replace(lqr.SETTINGS["quick"], learn_scale=learn_scale, episode_budget=75)
    task = lqr.lqr_task("known", reward_scale=settings.reward_scale)
    details = lqr.run_attention_gain(task, settings, seed=0).details
    scales = details["mean_exploration_scale"]
    assert len(scales) == settings.rl_iterations == 3
    # the critic's explained variance and the clipped fraction of every iteration, read from the loss
    assert len(details["explained_variance"]) == 3 and all(math.isfinite(v) for v in details["explained_variance"])
    assert len(details["clip_fraction"]) == 3 and all(0.0 <= f <= 1.0 for f in details["clip_fraction"])
    if learn_scale:
        # the first batch is collected before any update (the scale head reads the observation, so
        # near 0.005, not exactly); each update then moves it
        assert 0.0025 < scales[0] < 0.01 and len(set(scales)) == 3
    else:
        assert scales == pytest.approx([0.005] * 3, rel=1e-6)


@pytest.mark.parametrize(
    "flag, value, message",
    [
        ("--gain-layer-width", "0", "'0': expected a positive int or none"),
        ("--gain-layer-width", "wide", "'wide': expected a positive int or none"),
        ("--gain-layer-width", "2.5", "'2.5': expected a positive int or none"),
        ("--model-based-lr", "0", "--model-based-lr: 0.0: expected a finite number above 0"),
        ("--model-based-lr", "-0.001", "--model-based-lr: -0.001: expected a finite number above 0"),
        ("--reward-scale", "0", "--reward-scale: 0.0: expected a finite number above 0"),
        ("--reward-scale", "inf", "--reward-scale: inf: expected a finite number above 0"),
        ("--reward-scale", "x100", "--reward-scale: 'x100' is not a number"),
        ("--lr", "0", "--lr: 0.0: expected a finite number above 0"),
        ("--hold-exploration-scale", "0", "--hold-exploration-scale: 0.0: expected a finite number above 0"),
        ("--hold-exploration-scale", "1e-6", "--hold-exploration-scale: 1e-06: expected a scale above the floor 1e-05"),
        ("--lr-final-fraction", "0", "--lr-final-fraction 0.0: expected a fraction in (0, 1]"),
        ("--lr-final-fraction", "1.5", "--lr-final-fraction 1.5: expected a fraction in (0, 1]"),
        ("--lr-decay-from-episode", "100", "--lr-decay-from-episode needs --lr-final-fraction below 1"),
        ("--lr-decay-from-episode", "-1", "--lr-decay-from-episode: -1: expected an integer of at least 0"),
    ],
)
def test_the_experiment_refuses_a_bad_value_by_name_before_claiming_its_folder(flag, value, message, tmp_path, capsys):
    from benchmarl_gaingain.experiments import lqr

    with pytest.raises(SystemExit):
        lqr.main([flag, value, "--out", str(tmp_path / "out")])
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "arguments, message",
    [
        (["--methods", "zeroth_order", "backprop", "--lr-final-fraction", "0.1"],
         "--lr-final-fraction is read by the methods ours_known, ours_known_time, ours_proximity only; "
         "not by zeroth_order backprop"),
        (["--methods", "centralized_lqr", "--gain-layer-width", "4"],
         "--gain-layer-width is read by the methods ours_known, ours_known_time, ours_proximity, backprop, reinforce "
         "only; not by centralized_lqr"),
        (["--methods", "ours_known", "--model-based-lr", "1e-3"],
         "--model-based-lr is read by the methods backprop, reinforce only; not by ours_known"),
        (["--methods", "centralized_lqr", "zeroth_order", "--reward-scale", "100"],
         "--reward-scale is read by the methods ours_known, ours_known_time, ours_proximity only; "
         "not by centralized_lqr zeroth_order"),
        (["--methods", "backprop", "--lr", "1e-3"],
         "--lr is read by the methods ours_known, ours_known_time, ours_proximity only; not by backprop"),
        (["--methods", "backprop", "--hold-exploration-scale", "0.01"],
         "--hold-exploration-scale is read by the methods ours_known, ours_known_time, ours_proximity only; "
         "not by backprop"),
        (["--methods", "zeroth_order", "reinforce", "--normalise-critic-state"],
         "--normalise-critic-state is read by the methods ours_known, ours_known_time, ours_proximity only; "
         "not by zeroth_order reinforce"),
    ],
)
def test_an_option_that_no_chosen_method_reads_is_refused(arguments, message, tmp_path, capsys):
    from benchmarl_gaingain.experiments import lqr

    with pytest.raises(SystemExit):
        lqr.main([*arguments, "--out", str(tmp_path / "out")])
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_the_decay_must_begin_inside_the_episode_budget(tmp_path, capsys):
    from benchmarl_gaingain.experiments import lqr

    with pytest.raises(SystemExit):
        lqr.main(["--episode-budget", "400", "--lr-final-fraction", "0.1", "--lr-decay-from-episode", "400",
                  "--out", str(tmp_path / "out")])
    assert "--lr-decay-from-episode 400: expected fewer than the episode budget, 400" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_an_evaluation_leaves_the_global_random_stream_where_training_left_it():
    """GameCostCurve evaluates on a seeded env in the middle of training; the exploration noise and
    minibatches that training draws next come from torch's global stream, which must not rewind."""
    from benchmarl_gaingain.experiments import lqr

    task = lqr.lqr_task("known")
    env = lqr.evaluation_env(task, 4)
    zero = lqr.ModelPolicy(lambda states, step: torch.zeros_like(states), task.config["max_steps"], task.config["n_agents"])
    torch.manual_seed(123)
    expected = torch.rand(5)
    torch.manual_seed(123)
    lqr.evaluate(env, zero, task.config["max_steps"])
    assert torch.equal(torch.rand(5), expected)


def test_reward_scale_sets_the_rewards_that_ours_trains_on(tmp_path, monkeypatch):
    """``--reward-scale R``: the task ours trains on pays R per unit of stage cost in the known
    game and R / 100 in the proximity game (x(0) 10x wider), the default 1000 otherwise; the
    summary records it."""
    from benchmarl_gaingain.experiments import lqr

    trained_on = {}
    real_run = lqr.run_attention_gain

    def recording_run(task, settings, seed):
        trained_on[task.config["graph"]] = task.config["reward_scale"]
        return real_run(task, settings, seed)

    monkeypatch.setattr(lqr, "run_attention_gain", recording_run)
    out = tmp_path / "lqr"
    lqr.main(["--quick", "--methods", "ours_known", "ours_proximity", "--reward-scale", "100", "--out", str(out)])
    assert trained_on == {"known": pytest.approx(100.0), "proximity": pytest.approx(1.0)}
    assert json.loads((out / "summary.json").read_text())["settings"]["reward_scale"] == 100.0


def test_normalise_critic_state_divides_the_critic_states_by_each_game_s_initial_bound(tmp_path, monkeypatch):
    """``--normalise-critic-state``: ours trains with critic_state_scale = 0.1 on the known game
    and 1 on the proximity game (their initial state bounds), 1 without the option; the summary
    records it."""
    from benchmarl_gaingain.experiments import lqr

    trained_with = []
    real_run = lqr.run_attention_gain

    def recording_run(task, settings, seed):
        trained_with.append((task.config["graph"], task.config["critic_state_scale"]))
        return real_run(task, settings, seed)

    monkeypatch.setattr(lqr, "run_attention_gain", recording_run)
    for name, options in (("normalised", ["--normalise-critic-state"]), ("raw", [])):
        lqr.main(["--quick", "--methods", "ours_known", "ours_proximity", "--episode-budget", "25", *options,
                  "--out", str(tmp_path / name)])
        summary = json.loads((tmp_path / name / "summary.json").read_text())
        assert summary["settings"]["normalise_critic_state"] is bool(options)
    assert trained_with == [("known", 0.1), ("proximity", 1.0), ("known", 1.0), ("proximity", 1.0)]


def test_a_held_exploration_scale_stays_at_its_value_in_every_batch(tmp_path):
    """``--hold-exploration-scale S``: ours explores at S in every batch (not learned from 0.005),
    and the summary records the held mapping."""
    from benchmarl_gaingain.experiments import lqr

    out = tmp_path / "lqr"
    lqr.main(["--quick", "--methods", "ours_known", "--episode-budget", "75", "--hold-exploration-scale", "0.02",
              "--lr", "2e-3", "--out", str(out)])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["settings"]["learn_scale"] is False and summary["settings"]["lr"] == 2e-3
    assert summary["settings"]["scale_mapping"] == "biased_softplus_0.02_0.00001"
    assert summary["methods"]["ours_known"]["mean_exploration_scale"] == pytest.approx([0.02] * 3, rel=1e-6)
