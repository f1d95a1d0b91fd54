"""The unicycle navigation game: the same dynamics and cost as the DP-iLQR baseline, the
communication graph of the observations, batched instances, BenchMARL/hydra wiring, and the
experiment functions on a tiny setting."""

import math
import re
from dataclasses import replace

import pandas as pd
import pytest
import torch
from benchmarl.environments import task_config_registry
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import step_mdp

from benchmarl_gaingain.baselines.dp_ilqr import DTYPE, paper_instance, random_instance
from benchmarl_gaingain.experiments import navigation
from benchmarl_gaingain.models.attention_gain import AttentionGain
from benchmarl_gaingain.tasks.registry import STATE
from benchmarl_gaingain.tasks.unicycle_navigation import (
    GAMES,
    GROUP,
    observe,
    task_instance,
    TASK_NAME,
    TASKS,
    UnicycleNavigationClass,
    UnicycleNavigationTask,
)
from test_outputs_cli import strict_json
from test_plugin import compose, run_and_assert_every_group_trained, TINY_RUN



@pytest.fixture
def registered():
    """Registers the task the way plugin.register will, and leaves the registry as it was."""
    added = [name for name in TASKS if name not in task_config_registry]
    for name, task in TASKS.items():
        assert task_config_registry.setdefault(name, task) is task
    yield
    for name in added:
        del task_config_registry[name]


def make_env(num_envs: int, **config):
    task = UnicycleNavigationTask.UNICYCLE_NAVIGATION.get_from_yaml()
    task.config.update(config)
    return task.get_env_fun(num_envs=num_envs, continuous_actions=True, seed=0, device="cpu")()


def homing_controls(game: str, state: torch.Tensor) -> torch.Tensor:
    """[B, N, 2] controls within the game's bounds that drive every robot towards the origin at
    about 1 m/s, so that pairs meet whatever the instance."""
    bounds = torch.tensor(GAMES[game].control_bounds)
    bearing = torch.atan2(-state[..., 1], -state[..., 0]) - state[..., 3]
    turn = torch.atan2(torch.sin(bearing), torch.cos(bearing))  # wrapped to (-pi, pi]
    return torch.maximum(torch.minimum(torch.stack((1.0 - state[..., 2], 2 * turn), -1).float(), bounds), -bounds)


@pytest.mark.parametrize("game, proximity_weight", [("paper", 200.0), ("grid", 200.0), ("grid", 1.0e4)])
def test_dynamics_and_reward_are_dp_ilqr_rollout_and_cost(game, proximity_weight):
    seeds, n_agents = [3, 4, 5], 7
    env = make_env(len(seeds), game=game, instance_seeds=seeds, n_agents=n_agents, proximity_weight=proximity_weight)
    horizon = env.scenario.horizon
    td = env.reset()
    states, controls, rewards, game_costs = [env.scenario.state.clone()], [], [], []
    for k in range(horizon):
        controls.append(homing_controls(game, env.scenario.state))
        td[GROUP, "action"] = controls[-1]
        td = env.step(td)
        states.append(env.scenario.state.clone())
        rewards.append(td["next", GROUP, "reward"].squeeze(-1))
        game_costs.append(td["next", GROUP, "info", "game_cost"].squeeze(-1))
        assert td["next", "done"].all() == (k == horizon - 1)
        td = step_mdp(td)
    states, us = torch.stack(states, dim=1), torch.stack(controls, dim=1)  # [B, K + 1, N, 4], [B, K, N, 2]
    returns, total_game_costs = torch.stack(rewards, 1).sum(1), torch.stack(game_costs, 1).sum(1)  # [B, N]

    violations = 0
    for b, seed in enumerate(seeds):
        instance = {"paper": paper_instance, "grid": random_instance}[game]
        problem, side = instance(n_agents, seed, horizon=horizon, beta=proximity_weight)
        xs = problem.rollout(us[b].to(DTYPE))
        torch.testing.assert_close(states[b], xs, rtol=0, atol=1e-10)
        costs = problem.agent_costs(xs, us[b].to(DTYPE))
        # reward = -stage cost / (K L^2)
        torch.testing.assert_close(returns[b].to(DTYPE) * horizon * side**2, -costs, rtol=1e-5, atol=1e-3)
        torch.testing.assert_close(total_game_costs[b].to(DTYPE), costs, rtol=1e-5, atol=1e-3)
        violations += int((problem.pair_distances(xs) < problem.d_prox).sum()) - (horizon + 1) * n_agents
    assert violations > 0, "the controls should bring some pairs inside d_prox, or the pair cost goes untested"


def test_observations_mask_robots_beyond_comm_radius():
    # Robot 1 is 0.3 m ahead of robot 0, robot 2 is 2 m away; robot 1 faces +y at 1 m/s.
    state = torch.tensor([[[0.0, 0.0, 0.0, 0.0], [0.3, 0.0, 1.0, math.pi / 2], [2.0, 0.0, 0.5, 1.0]]], dtype=DTYPE)
    goals = torch.tensor([[[1.0, 0.0, 0.0, 0.0], [0.3, 1.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0]]], dtype=DTYPE)
    obs = observe(state, goals, comm_radius=0.5, body_frame=True)
    torch.testing.assert_close(obs["neighbour_mask"][0], torch.tensor([[1.0, 0.0], [1.0, 0.0], [0.0, 0.0]]))
    # Robot 0's frame is the world frame: robot 1 at +0.3 m ahead, moving to the left at 1 m/s.
    torch.testing.assert_close(obs["neighbour_states"][0, 0, 0], torch.tensor([0.3, 0.0, 0.0, 1.0]))
    assert not obs["neighbour_states"][0, 0, 1].any() and not obs["neighbour_states"][0, 2].any()
    # Robot 1 faces +y and its goal is 1 m ahead; own velocity in its frame is (v, 0).
    torch.testing.assert_close(obs["own_state"][0, 1], torch.tensor([-1.0, 0.0, 1.0, 0.0]))

    moved = state.clone()
    moved[0, 2, :2] = torch.tensor([-1.0, 3.0])  # anywhere beyond r_comm of robots 0 and 1
    moved_obs = observe(moved, goals, comm_radius=0.5, body_frame=True)
    for key in obs:
        assert torch.equal(obs[key][:, :2], moved_obs[key][:, :2]), key

    # The paper's world frame: differences of states, own state relative to the goal.
    world = observe(state, goals, comm_radius=0.5, body_frame=False)
    torch.testing.assert_close(world["neighbour_mask"], obs["neighbour_mask"])
    torch.testing.assert_close(world["neighbour_states"][0, 1, 0], (state[0, 0] - state[0, 1]).float())
    torch.testing.assert_close(world["own_state"][0], (state[0] - goals[0]).float())
    assert not world["neighbour_states"][0, 0, 1].any() and not world["neighbour_states"][0, 2].any()
    moved_world = observe(moved, goals, comm_radius=0.5, body_frame=False)
    for key in world:
        assert torch.equal(world[key][:, :2], moved_world[key][:, :2]), key

    # The body frame with the heading error (the paper game weighs the heading): it replaces the
    # lateral velocity, always 0, and nothing else changes.
    with_heading = observe(state, goals, comm_radius=0.5, body_frame=True, heading_error=True)
    torch.testing.assert_close(with_heading["own_state"][0, 1], torch.tensor([-1.0, 0.0, 1.0, math.pi / 2]))
    assert torch.equal(with_heading["own_state"][..., :3], obs["own_state"][..., :3])
    assert torch.equal(with_heading["neighbour_states"], obs["neighbour_states"])


@pytest.mark.parametrize("game", sorted(GAMES))
@pytest.mark.parametrize("frame", ["body", "world"])
@pytest.mark.parametrize("observe_time", [False, True])
def test_observations_and_critic_state_are_those_of_the_game_state(game, frame, observe_time):
    task = UnicycleNavigationTask.UNICYCLE_NAVIGATION.get_from_yaml()
    task.config.update(game=game, instance_seeds=[0, 1], n_agents=5, observe_time=observe_time, observation_frame=frame)
    env = task.get_env_fun(num_envs=2, continuous_actions=True, seed=0, device="cpu")()
    env = TransformedEnv(env, Compose(*task.get_env_transforms(env)))
    td = env.rollout(3, policy=None, break_when_any_done=False)[:, -1]["next"]
    scenario = env.base_env.scenario
    expected = observe(
        scenario.state, scenario.goals, comm_radius=0.5, body_frame=frame == "body", heading_error=game == "paper"
    )
    for key, value in expected.items():
        assert torch.equal(td[GROUP, "observation", key], value), key
    observed = set(td[GROUP, "observation"].keys())
    assert ("own_features" in observed) == observe_time
    if observe_time:  # the time to go after 3 steps
        torch.testing.assert_close(td[GROUP, "observation", "own_features"], torch.full((2, 5, 1), 1 - 3 / 100))
    # The critic's global state: every robot's world-frame game state, then the elapsed fraction.
    world = td[STATE][:, :-1].view(2, 5, 8)
    torch.testing.assert_close(world[..., :2], (scenario.state[..., :2] - scenario.goals[..., :2]).float())
    torch.testing.assert_close(world[..., 2:5], scenario.state[..., :3].float())
    torch.testing.assert_close(world[..., 7], (scenario.state[..., 3] - scenario.goals[..., 3]).float())
    torch.testing.assert_close(td[STATE][:, -1], torch.full((2,), 3 / scenario.horizon))


@pytest.mark.parametrize("game", sorted(GAMES))
def test_control_bounds_are_the_games(game):
    env = make_env(1, game=game, instance_seeds=[0], n_agents=2)
    for agent in env.scenario.world.agents:
        assert list(agent.u_range) == [GAMES[game].max_acceleration, GAMES[game].max_turn_rate]


def test_batched_envs_play_their_instances_and_random_mode_draws_from_the_pool():
    seeds = [7, 8]
    env = make_env(4, game="grid", instance_seeds=seeds, n_agents=4)
    env.reset()
    for e in range(4):
        problem, _ = random_instance(4, seeds[e % 2])
        torch.testing.assert_close(env.scenario.state[e], problem.x0)
        torch.testing.assert_close(env.scenario.goals[e], problem.goals)

    env.rollout(5, break_when_any_done=False)
    moved = env.scenario.state.clone()
    env.scenario.reset_world_at(env_index=1)
    torch.testing.assert_close(env.scenario.state[1], random_instance(4, seeds[1])[0].x0)
    assert torch.equal(env.scenario.state[[0, 2, 3]], moved[[0, 2, 3]]) and env.scenario.time[1] == 0

    pool = 3
    env = make_env(16, game="grid", n_agents=20, random_pool_size=pool)
    env.reset()
    starts = torch.stack([random_instance(20, seed)[0].x0 for seed in range(pool)])
    drawn = (env.scenario.state.unsqueeze(1) == starts).all(-1).all(-1)  # [B, pool]
    assert drawn.sum(-1).eq(1).all(), "every env plays exactly one instance of the pool"
    assert drawn.any(0).sum() > 1, "envs draw different instances"


def test_settings_comm_radius_reaches_the_robots_observations():
    """A robot 0.8 m away is observed at comm_radius 1.0, not at the paper's 0.5."""
    seen = {}
    for radius in (0.5, 1.0):
        config = navigation.game_config(replace(navigation.FULL, comm_radius=radius), n_agents=2)
        env = make_env(1, **{key: config[key] for key in ("game", "comm_radius", "observe_time", "observation_frame")},
                       instance_seeds=[0], n_agents=2)
        env.reset()
        env.scenario.state[0, 1, :2] = env.scenario.state[0, 0, :2] + torch.tensor([0.8, 0.0], dtype=torch.float64)
        env.scenario._state_changed()  # the scenario caches each step's observations
        seen[radius] = env.scenario.observation(env.scenario.world.agents[0])["neighbour_mask"][0, 0].item()
    assert seen == {0.5: 0.0, 1.0: 1.0}


def test_invalid_config_names_the_field():
    with pytest.raises(ValueError, match="n_agents=1"):
        make_env(1, n_agents=1)
    with pytest.raises(ValueError, match="instance_seeds"):
        make_env(1, instance_seeds=[])
    with pytest.raises(ValueError, match=r"game='papers': expected one of \['grid', 'paper'\]"):
        make_env(1, game="papers")
    with pytest.raises(ValueError, match="observe_time=1"):
        make_env(1, observe_time=1)
    with pytest.raises(ValueError, match=r"observation_frame='robot': expected one of \['body', 'world'\]"):
        make_env(1, observation_frame="robot")


def test_task_composes_through_hydra_and_mappo_trains_one_iteration(registered, tmp_path):
    from benchmarl.hydra_config import load_experiment_from_hydra, load_task_config_from_hydra

    cfg = compose(["algorithm=mappo", "model=attention_gain", f"task={TASK_NAME}"])
    task = load_task_config_from_hydra(cfg.task, TASK_NAME)
    assert isinstance(task, UnicycleNavigationClass) and task.config["n_agents"] == 7

    # BenchMARL's default MLP critic reads the global state; one value per robot.
    run = ["algorithm=mappo", "algorithm.share_param_critic=false", "model=attention_gain", f"task={TASK_NAME}"]
    cfg = compose([*run, *TINY_RUN, "task.random_pool_size=8", f"experiment.save_folder={tmp_path}"])
    experiment = load_experiment_from_hydra(cfg, task_name=TASK_NAME)
    assert list(experiment.group_map) == [GROUP] and len(experiment.group_map[GROUP]) == 7
    actor = next(m for m in experiment.policy.modules() if isinstance(m, AttentionGain))
    assert actor.layout.name == "structured" and actor.share_params
    run_and_assert_every_group_trained(experiment)


def test_experiment_functions_write_their_files(registered, tmp_path):
    settings = navigation.Settings(
        iterations=1,
        envs=2,
        epochs=1,
        minibatch_size=100,
        evaluation_instances=2,
        ilqr_budgets=(1, 2),
        scalability_agents=(4, 7),
        scalability_instances=2,
        sweep_iterations=1,
        backprop_iterations=3,
        backprop_eval_every=2,
    )
    results, policies = tmp_path / "results", tmp_path / "policies"
    comparison = navigation.compare(settings, results, policies, command="test")
    table = navigation.scalability(settings, results, policies, command="test")
    swept = navigation.sweep(settings, results, "test", variants=("world_gamma_1", "body_gamma_1_time"))
    per_size = navigation.scalability_per_size(replace(settings, scalability_agents=(3,)), results, policies, "test")
    model_based = navigation.backprop(settings, results, command="test")

    for name in ("comparison.csv", "comparison.png", "trajectories.png", "comparison.json", "scalability.csv",
                 "scalability.png", "scalability.json", "sweep.csv", "sweep.png", "sweep.json",
                 "scalability_per_size.csv", "scalability_per_size.png", "scalability_per_size.json",
                 "backprop.csv", "backprop.png", "backprop.json"):
        assert (results / name).is_file(), name
    assert (policies / f"{GROUP}.pt").is_file()
    saved = pd.read_csv(results / "comparison.csv")
    assert list(saved.groupby("method").iteration.apply(list).items()) == [
        ("attention_gain", [0, 1]),
        ("dp_ilqr", [1, 2]),
    ]
    assert comparison.normalized_cost_mean.gt(0).all()
    # The same policy on the same instances: the scalability row of 7 robots is the last
    # evaluation of training.
    final = comparison[comparison.method == "attention_gain"].iloc[-1]
    seven = table[(table.n_agents == 7) & (table.method == "attention_gain")].iloc[0]
    assert seven.normalized_cost_mean == pytest.approx(final.normalized_cost_mean)
    # DP-iLQR at every size, on the instances ours played; the two scales differ by L^2 = N^2.
    assert sorted(table.groupby("n_agents").method.apply(sorted).map(tuple).unique()) == [
        ("attention_gain", "bounded_plan", "dp_ilqr")
    ]
    for row in table.itertuples():  # the paper's game: L = N for every instance
        assert row.arena_side == row.n_agents
        assert row.per_agent_cost_mean == pytest.approx(row.normalized_cost_mean * row.n_agents**2)
    terms = table[[f"normalized_{name}_cost_mean" for name in ("running", "terminal", "effort", "pair")]]
    assert terms.sum(axis=1).to_numpy() == pytest.approx(table.normalized_cost_mean.to_numpy())
    for row in comparison.itertuples():
        assert row.per_agent_cost_mean == pytest.approx(row.normalized_cost_mean * 7**2)
    assert list(per_size.method) == ["attention_gain", "dp_ilqr", "bounded_plan"] and (per_size.n_agents == 3).all()
    assert (policies / "per_size" / "3_robots" / f"{GROUP}.pt").is_file()
    assert list(swept.variant.unique()) == ["world_gamma_1", "body_gamma_1_time"]
    assert list(swept.groupby("variant", sort=False).observation_frame.first()) == ["world", "body"]
    # backprop: iterations 0, 2, 3 (every 2, and the last), each a descent on its own instances.
    curve = model_based[model_based.method == "backprop"]
    assert list(curve.iteration) == [0, 2, 3]
    # The gains start at zero: iteration 0 is zero control; training moves it.
    standing = navigation.scores([
        navigation.Plan(problem, side, torch.zeros(100, 7, 2, dtype=DTYPE))
        for problem, side in (task_instance({"game": "paper", "n_agents": 7, "max_steps": 100, "proximity_weight": 200.0}, seed)
                              for seed in navigation.evaluation_seeds(2))
    ])
    assert curve.normalized_cost_mean.iloc[0] == pytest.approx(standing["normalized_cost_mean"], rel=1e-12)
    assert curve.normalized_cost_mean.iloc[-1] != curve.normalized_cost_mean.iloc[0]
    record = strict_json((results / "backprop.json").read_text())
    assert record["max_control_mismatch_env_vs_training"] < 1e-5, "the env plays the controls training rolled out"
    assert swept.groupby("variant").iteration.max().eq(settings.sweep_iterations).all()
    for name in ("comparison.json", "scalability.json"):
        record = strict_json((results / name).read_text())
        assert record["command"] == "test" and record["seed"] == 0 and record["versions"]["vmas"]


def test_a_resumed_per_size_run_plays_the_sizes_it_finished_and_trains_the_rest(registered, tmp_path, monkeypatch):
    settings = navigation.Settings(
        iterations=1, envs=2, epochs=1, minibatch_size=100, ilqr_budgets=(1,), scalability_agents=(2, 3),
        scalability_instances=2,
    )
    results, policies = tmp_path / "results", tmp_path / "policies"
    first = navigation.scalability_per_size(replace(settings, scalability_agents=(2,)), results, policies, "first")
    record = strict_json((policies / "per_size" / "2_robots" / navigation.TRAINING_RECORD).read_text())
    assert record["command"] == "first" and record["n_agents"] == 2 and record["iterations"] == 1
    assert [row["iteration"] for row in record["curve"]] == [0, 1]
    # The policy is scored from its file: the curve's last row is the same policy on the same instances.
    assert first.normalized_cost_mean.iloc[0] == pytest.approx(record["curve"][-1]["normalized_cost_mean"])

    trained = []
    real_train = navigation.train
    monkeypatch.setattr(navigation, "train", lambda s, folder, n: trained.append(n) or real_train(s, folder, n))
    resumed = navigation.scalability_per_size(settings, tmp_path / "resumed", policies, "second", resume=True)
    assert trained == [3], "the finished size is played from its file, the other one trained"
    scored = first.columns.drop("seconds")  # the solvers' times are the one column a rerun changes
    pd.testing.assert_frame_equal(resumed[scored].iloc[: len(first)], first[scored])
    assert strict_json((tmp_path / "resumed" / "scalability_per_size.json").read_text())["training_seconds"]["2"] == (
        record["training_seconds"]
    )

    with pytest.raises(ValueError, match=r"2_robots/training.json was trained with other settings \(iterations: \[1\]"):
        navigation.scalability_per_size(replace(settings, iterations=2), tmp_path / "other", policies, "x", resume=True)
    (policies / "per_size" / "2_robots" / navigation.TRAINING_RECORD).unlink()
    with pytest.raises(FileNotFoundError, match="holds robots.pt but not training.json"):
        navigation.scalability_per_size(settings, tmp_path / "other", policies, "x", resume=True)


def test_a_diverged_compare_names_the_iteration_and_keeps_the_curve_until_a_rerun_replaces_it(registered, tmp_path, monkeypatch):
    settings = navigation.Settings(iterations=2, envs=2, epochs=1, minibatch_size=100, evaluation_instances=2, ilqr_budgets=(1,))
    results, policies = tmp_path / "results", tmp_path / "policies"
    evaluate = navigation.IterationEvaluator.on_train_end

    def poisoned(self, training_td, group):  # as a NaN gradient would leave it after iteration 2
        if len(self.rows) == 2:
            next(self.experiment.policy.parameters()).data[0] = float("nan")
        evaluate(self, training_td, group)

    monkeypatch.setattr(navigation.IterationEvaluator, "on_train_end", poisoned)
    with pytest.raises(navigation.TrainingDiverged, match=r"after iteration 2 the policy's parameters .+ hold NaN or inf; "
                       r"the last finite policy, iteration 1, cost / L\^2 "):
        navigation.compare(settings, results, policies, command="diverging")
    curve = pd.read_csv(results / "diverged_curve.csv")
    assert list(curve.iteration) == [0, 1] and curve.normalized_cost_mean.gt(0).all()
    record = strict_json((results / "diverged.json").read_text())
    assert record["command"] == "diverging" and "after iteration 2" in record["error"]
    assert not (results / "comparison.csv").exists() and not (policies / f"{GROUP}.pt").exists()

    monkeypatch.setattr(navigation.IterationEvaluator, "on_train_end", evaluate)
    navigation.compare(settings, results, policies, command="rerun")  # what --overwrite lets run here
    written = set(navigation.OUTPUT_FILES["compare"]) - set(navigation.DIVERGED_FILES)
    assert sorted(path.name for path in results.iterdir()) == sorted(written)


@pytest.mark.parametrize("name", sorted(navigation.SWEEP_VARIANTS))
def test_every_sweep_variant_changes_settings_that_exist(name):
    changes = navigation.SWEEP_VARIANTS[name]
    variant = replace(navigation.FULL, **changes)  # TypeError on a field Settings does not have
    assert changes and all(getattr(variant, key) == value for key, value in changes.items())


@pytest.mark.parametrize("arguments", [["compare", "--resume"], ["scalability-per-size", "--resume", "--overwrite"]])
def test_resume_is_refused_outside_a_per_size_run_and_with_overwrite(arguments, capsys):
    with pytest.raises(SystemExit):
        navigation.main(arguments)
    assert "--resume is an option of scalability-per-size alone, and not with --overwrite" in capsys.readouterr().err


@pytest.mark.parametrize(
    "final_fraction, start, expected",
    [(1.0, 0, (1e-3, 1e-3, 1e-3)), (0.1, 0, (1e-3, 5.5e-4, 1e-4)), (0.1, 1, (1e-3, 1e-3, 1e-4))],
)
def test_settings_lr_final_fraction_decays_the_experiments_learning_rate(
    registered, tmp_path, final_fraction, start, expected
):
    """Settings.lr_final_fraction reaches the optimizers of navigation's MAPPO run: linear from
    iteration lr_decay_start to the last, from lr to that fraction of it; 1.0 keeps BenchMARL's
    constant rate."""
    from test_lr_schedule import LrRecorder

    settings = replace(navigation.FULL, iterations=3, envs=2, epochs=1, minibatch_size=100, lr=1e-3,
                       lr_final_fraction=final_fraction, lr_decay_start=start)
    task = navigation.UnicycleNavigationTask.UNICYCLE_NAVIGATION.get_task(navigation.game_config(settings, n_agents=2))
    recorder = LrRecorder()
    navigation.mappo_experiment(settings, task, str(tmp_path), [recorder]).run()
    steps_per_iteration = len(recorder.rates) // 3
    per_iteration = [recorder.rates[i * steps_per_iteration] for i in range(3)]
    assert per_iteration == [[pytest.approx(rate)] for rate in expected]


@pytest.mark.parametrize(
    "experiment, arguments, message",
    [
        ("compare", ["--lr-final-fraction", "0"], r"--lr-final-fraction 0.0: expected a fraction in \(0, 1\]"),
        ("compare", ["--lr-decay-from-iteration", "5"], "--lr-decay-from-iteration needs --lr-final-fraction below 1"),
        ("compare", ["--lr-final-fraction", "0.1", "--iterations", "10", "--lr-decay-from-iteration", "10"],
         "--lr-decay-from-iteration 10: expected fewer than the training iterations, 10"),
        # a sweep's variants run sweep_iterations (20), not compare's 100
        ("sweep", ["--lr-final-fraction", "0.1", "--lr-decay-from-iteration", "50"],
         f"--lr-decay-from-iteration 50: expected fewer than the training iterations, {navigation.FULL.sweep_iterations}"),
        # backprop trains by Adam per instance, scalability trains nothing: neither reads them
        ("backprop", ["--lr-final-fraction", "0.1"],
         "--lr-final-fraction is read by the experiments compare, sweep, scalability-per-size only; not by backprop"),
        ("scalability", ["--lr-final-fraction", "0.1", "--lr-decay-from-iteration", "5"],
         "--lr-final-fraction is read by the experiments compare, sweep, scalability-per-size only; not by scalability"),
        ("scalability", ["--iterations", "10"],
         "--iterations is read by the experiments compare, sweep, scalability-per-size, backprop only; not by scalability"),
    ],
)
def test_a_learning_rate_schedule_the_run_cannot_follow_is_refused_before_training(
    experiment, arguments, message, capsys, tmp_path
):
    with pytest.raises(SystemExit):
        navigation.main([experiment, "--results-dir", str(tmp_path / "r"), "--policy-dir", str(tmp_path / "p"), *arguments])
    assert re.search(message, capsys.readouterr().err)
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("lmbda", [0.9, 1.0])
def test_settings_lmbda_is_the_advantage_estimators(registered, tmp_path, lmbda):
    settings = replace(navigation.FULL, iterations=1, envs=2, lmbda=lmbda)
    task = navigation.UnicycleNavigationTask.UNICYCLE_NAVIGATION.get_task(navigation.game_config(settings, n_agents=2))
    experiment = navigation.mappo_experiment(settings, task, str(tmp_path))
    estimator = experiment.losses[GROUP].value_estimator
    assert (estimator.lmbda.item(), estimator.gamma.item()) == pytest.approx((lmbda, settings.gamma))
