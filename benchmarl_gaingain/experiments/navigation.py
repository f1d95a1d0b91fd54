"""The navigation experiments of the paper's Section ``subsec:ilqr_results``.

    python -m benchmarl_gaingain.experiments.navigation compare [--game paper|grid] [--quick]
    python -m benchmarl_gaingain.experiments.navigation scalability [--game paper|grid] [--quick]
    python -m benchmarl_gaingain.experiments.navigation scalability-per-size [--game paper|grid] [--quick]
    python -m benchmarl_gaingain.experiments.navigation sweep [--game paper|grid] [--quick]
    python -m benchmarl_gaingain.experiments.navigation backprop [--game paper|grid] [--quick]

``--game`` is the task's preset (``tasks/unicycle_navigation.py``, GAMES): ``paper`` (default,
the paper's game) or ``grid`` (the project's first game). Each game has its own folders,
results/navigation/<game>/ and policies/navigation/<game>/.

``compare`` (Figs. dp_ilqr_example and dp_ilqr_animation): trains attention_gain with MAPPO
(BenchMARL's Experiment API; MLP critic of the global state, one value per robot) on random
instances of the 7-robot game: model-free, one policy for every instance. Deviations from
BenchMARL's defaults, for the reasons in ``Settings``: gamma = 1, GAE lambda = 1, the time to go observed, an
exploration scale held at 0.1 and lr 3e-4. Before training and after every iteration, the deterministic policy
plays a fixed set of evaluation instances (one batched env). DP-iLQR solves the same instances
with a budget of t iLQR iterations per sub-problem, t = 1, 2, ... (tolerance 1e-6): its cost
after t solver iterations. DP-iLQR is unconstrained, as in the authors' code, while ours is held to
the game's control bounds: the bounded planner (``baselines.bounded_plan``) is the second
reference, the plan within those bounds that L-BFGS-B reaches from DP-iLQR's (a dotted line in
comparison.png; comparison.json's gap_to_bounded_plan). Writes comparison.csv, comparison.png, trajectories.png and
comparison.json (with ours' gap to DP-iLQR at iteration 100 and at the end), and saves the policy
(state_dict with the model, critic, algorithm and task configs, through
``policy_io.export_group_policies``) as policies/navigation/<game>/robots.pt.

``scalability`` (Fig. scalability, Table scalability): the saved 7-robot policy, unchanged, on 4,
7, 8, 10 and 15 robots, 20 random instances each, beside DP-iLQR and the bounded planner on the same instances. Writes
scalability.csv, scalability.png and scalability.json and prints the table, with the paper's
numbers beside the per-agent cost (their scale; the paper retrains ours per instance).

``scalability-per-size``: the paper's protocol, labelled so: a policy trained for each team size
(the same MAPPO settings and iterations as compare's), evaluated on the same instances of that
size beside DP-iLQR. Writes scalability_per_size.csv/png/json; policies go to
policies/navigation/<game>/per_size/<N>_robots/robots.pt, each beside its training.json.
``--resume`` continues a stopped run: the sizes it finished are played, not retrained. (The
paper retrains per instance.)

``sweep``: short trainings (``sweep_iterations``) of the variants in SWEEP_VARIANTS (discount,
time to go, exploration scale), scored like compare's, beside converged DP-iLQR. Writes
sweep.csv, sweep.png and sweep.json.

``backprop``: the authors' protocol as a labelled method: a fresh ours per evaluation instance,
trained on it by backpropagation through the known dynamics and cost, beside converged DP-iLQR.
Writes backprop.csv, backprop.png and backprop.json.

Both methods are scored by the same code on the same instances: a plan (its controls) is rolled
out by ``NavigationProblem.rollout`` and costed by ``NavigationProblem.agent_costs`` (the env's
reward is minus that cost over K L^2; the tests check it). Two scales are reported per instance:
the normalised cost mean_i J_i / L^2 with L the arena side (quadratic costs grow with squared
distances, so it stays of the same order for every N), and the per-agent cost mean_i J_i, the
authors' normalisation and the paper's scale. Evaluation instances have seeds from 1_000_000 on,
disjoint from the training pool (seeds below the task's random_pool_size).

``--quick`` is a small setting (under 3 minutes on 2 cores, for CI) that writes under the game's
quick/ subfolders, never over the full results. Files of an earlier run (results, and compare's
policy) are replaced only with ``--overwrite``.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, replace
from functools import cached_property
from pathlib import Path
from typing import Sequence

import numpy as np
import pandas as pd
import torch
from benchmarl.algorithms import MappoConfig
from benchmarl.experiment import Callback, Experiment, ExperimentConfig
from benchmarl.models import MlpConfig
from matplotlib.figure import Figure
from matplotlib.patches import Circle
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tqdm import tqdm

from benchmarl_gaingain.baselines.bounded_plan import bounded_plan
from benchmarl_gaingain.baselines.dp_ilqr import (
    DTYPE,
    ILQRSettings,
    NavigationProblem,
    dp_ilqr,
    trajectory_metrics,
    unicycle_step,
)
from benchmarl_gaingain.lr_schedule import check_decay_arguments, lr_decay_callbacks
from benchmarl_gaingain.models import AttentionGainConfig
from benchmarl_gaingain.models.attention_gain import AttentionGain
from benchmarl_gaingain.output_files import (
    atomic_path, claim_output_dir, int_at_least, OutputExistsError, refuse_unread_options, write_json
)
from benchmarl_gaingain.policy_io import export_group_policies, load_group_policy
from benchmarl_gaingain.tasks.unicycle_navigation import (
    GAMES,
    GROUP,
    TASK_NAME,
    UnicycleNavigationClass,
    UnicycleNavigationTask,
    nearest_distances,
    observation_options,
    observe,
    task_instance,
    time_to_go,
)
from benchmarl_gaingain.training_trace import TrainingTrace
from benchmarl_gaingain.versions import package_versions

TRAINING_AGENTS = 7
# DP-iLQR's stopping tolerance (relative cost decrease), that of the authors' baseline script.
ILQR_TOLERANCE = 1e-6
EVALUATION_SEED_OFFSET = 1_000_000
TRAINING_RECORD = "training.json"  # beside each per-size policy: its settings, time and curve
# Settings that a per-size policy's training and scoring do not read: a resumed run may change them.
NOT_IN_A_SIZES_TRAINING = frozenset(
    {"scalability_agents", "ilqr_budgets", "sweep_iterations", "backprop_iterations", "backprop_eval_every", "backprop_lr"}
)
RESULTS = Path("results/navigation")
POLICIES = Path("policies/navigation")
# What compare writes instead of its files when training diverges (the curve up to it).
DIVERGED_FILES = ("diverged_curve.csv", "diverged.json")
# What each experiment writes into the results folder (compare also writes <policy dir>/robots.pt).
OUTPUT_FILES = {
    "compare": ("comparison.csv", "comparison.png", "trajectories.png", "comparison.json", *DIVERGED_FILES),
    "scalability": ("scalability.csv", "scalability.png", "scalability.json"),
    "scalability-per-size": ("scalability_per_size.csv", "scalability_per_size.png", "scalability_per_size.json"),
    "sweep": ("sweep.csv", "sweep.png", "sweep.json"),
    "backprop": ("backprop.csv", "backprop.png", "backprop.json"),
}
# The experiments that read each training option: those that train attention_gain with MAPPO
# read its learning-rate options, and backprop (Adam per instance) its iterations too.
MAPPO_EXPERIMENTS = ("compare", "sweep", "scalability-per-size")
EXPERIMENTS_READING = {
    "--lr-final-fraction": MAPPO_EXPERIMENTS,
    "--lr-decay-from-iteration": MAPPO_EXPERIMENTS,
    "--iterations": (*MAPPO_EXPERIMENTS, "backprop"),
}
# Short names of the methods in printed tables.
METHOD_LABELS = {"attention_gain": "ours", "dp_ilqr": "DP-iLQR", "bounded_plan": "bounded"}
# Table scalability of the paper: mean_i J_i (per-agent total cost, no arena term), mean and std
# over 20 instances, ours trained per instance.
PAPER_SCALABILITY = {4: (277, 116), 7: (241, 103), 8: (308, 134), 10: (248, 84), 15: (290, 73)}


@dataclass(frozen=True)
class Settings:
    game: str = "paper"  # the task's preset (tasks/unicycle_navigation.py, GAMES)
    # The time to go in every robot's own features: a time-invariant policy cannot plan for the
    # terminal cost M_K at step K.
    observe_time: bool = True
    # BenchMARL's default 0.99 discounts the terminal term (100 M at step 100) by 0.37.
    gamma: float = 1.0
    # GAE's lambda. BenchMARL's 0.9 lets the terminal cost at step K reach the advantage of the
    # action at step k only through lambda^(K - k) and the critic's values: on the paper game every
    # 0.9 run climbed back after 23 iterations, even with the lr decayed 10x, while 0.97 and 1.0
    # (Monte-Carlo returns, no bias from the critic) descend at every iteration to 48.8 and 45.2
    # at 60 against 90.6 (results/navigation/paper/README.md, sweep_lmbda_60).
    lmbda: float = 1.0
    iterations: int = 100  # the paper's 100 training iterations
    envs: int = 60  # frames per iteration = envs * K: every env plays one whole game
    epochs: int = 5  # PPO passes over each iteration's frames
    minibatch_size: int = 1000
    # The paper's eta is 1e-3; on the paper game every variant at 1e-3 climbed back after 8-15
    # iterations, and 3e-4 with the scale 0.1 was the one variant that descended throughout
    # (results/navigation/paper/README.md, the sweeps).
    lr: float = 3e-4
    # MAPPO's learning rate at the last iteration, as a fraction of lr (linear decay over the
    # run's iterations, lr_schedule.LinearLrDecay); 1.0 keeps it constant, BenchMARL's way.
    lr_final_fraction: float = 1.0
    # Iterations at the constant rate before that decay begins (0: from the first). With the scale
    # held the constant-rate curve flattens after iteration 250 and a 500-iteration run diverged
    # after 314 (results/navigation/paper/README.md, compare_held_500): a late decay keeps the
    # first iterations of compare_held_300 and makes the last steps small.
    lr_decay_start: int = 0
    # Initial std of the actions before the tanh squashing (BenchMARL's default is 1.0): on 2-robot
    # grid games, 1.0 gave no improvement in 30k frames, 0.3 a third of the initial cost in 54k
    # frames; 0.1 with lr 3e-4 on the paper game (above).
    exploration_scale: float = 0.1
    # false: the exploration scale stays at exploration_scale (AttentionGainConfig.learn_scale).
    # Held: PPO's clip bounds each update's move of the actions to about 0.2 scale, and the learned
    # scale shrank 0.1 -> 0.018 over compare_300 (entropy_coef 0) while each 50 iterations gained
    # half what the previous 50 did; held at 0.1 the cost at 100 iterations was 29.9 against 39.1,
    # at 250 22.4 against 32.1 (results/navigation/paper/README.md, sweep_fixed_scale_lmbda_1_250).
    learn_scale: bool = False
    observation_frame: str = "body"  # the task's (tasks/unicycle_navigation.py)
    # r_comm, who a robot observes: the paper's equals d_prox (0.5 m), so a robot sees another
    # only once inside the disc where the pair cost starts; larger radii let it see contacts coming.
    comm_radius: float = 0.5
    evaluation_instances: int = 20
    ilqr_budgets: tuple[int, ...] = (*range(1, 11), ILQRSettings.max_iterations)
    scalability_agents: tuple[int, ...] = (4, 7, 8, 10, 15)
    scalability_instances: int = 20
    sweep_iterations: int = 20  # per variant of ``sweep``
    # ``backprop``, the authors' protocol: Adam at their learning rate, one rollout per iteration;
    # they run 10 000 iterations per instance, we the paper's figure's first 100 by default.
    backprop_iterations: int = 100
    backprop_eval_every: int = 10
    backprop_lr: float = 1e-3
    seed: int = 0


FULL = Settings()
QUICK = Settings(
    iterations=8,
    envs=20,
    epochs=3,
    minibatch_size=1000,
    evaluation_instances=4,
    ilqr_budgets=(1, 2, 3),
    scalability_instances=3,
    sweep_iterations=2,
    backprop_iterations=2,
    backprop_eval_every=1,
)


def evaluation_seeds(count: int) -> list[int]:
    return list(range(EVALUATION_SEED_OFFSET, EVALUATION_SEED_OFFSET + count))


def navigation_task(config: dict, n_agents: int, instance_seeds: Sequence[int]) -> UnicycleNavigationClass:
    """The task with ``config`` (a task config dict) for ``n_agents`` robots on these fixed instances."""
    return UnicycleNavigationTask.UNICYCLE_NAVIGATION.get_task(
        {**config, "n_agents": n_agents, "instance_seeds": list(instance_seeds)}
    )


@dataclass
class Plan:
    """Controls us [K, N, 2] on one instance, with the instance and its arena side."""

    problem: NavigationProblem
    side: float
    us: torch.Tensor

    @cached_property
    def xs(self) -> torch.Tensor:  # [K + 1, N, 4]
        return self.problem.rollout(self.us)


def instance_plans(task: UnicycleNavigationClass, controls: Sequence[torch.Tensor]) -> list[Plan]:
    """Plans on the task's fixed instances, in env order."""
    return [
        Plan(*task_instance(task.config, seed), us) for seed, us in zip(task.config["instance_seeds"], controls)
    ]


def scores(plans: Sequence[Plan]) -> dict[str, float]:
    """Normalised cost, collision-constraint violations and goal reaching over instances."""
    agent_terms = [p.problem.cost_terms(p.xs, p.us) for p in plans]  # J_i = their sum (agent_costs)
    per_agent = np.array([sum(t.values()).mean().item() for t in agent_terms])
    costs = per_agent / np.array([p.side**2 for p in plans])
    metrics = [trajectory_metrics(p.problem, p.xs) for p in plans]
    violations = np.array([m.violations for m in metrics])
    # normalized_cost_mean by term (they add up to it): where a method's cost comes from
    terms = [{name: term.mean().item() / p.side**2 for name, term in t.items()} for p, t in zip(plans, agent_terms)]
    return {
        "normalized_cost_mean": costs.mean(),
        "normalized_cost_std": costs.std(),
        **{f"normalized_{name}_cost_mean": np.mean([t[name] for t in terms]) for name in terms[0]},
        # The authors' normalisation (their scalability_table.py): mean_i J_i, no arena term.
        "per_agent_cost_mean": per_agent.mean(),
        "per_agent_cost_std": per_agent.std(),
        "violations_mean": violations.mean(),
        "violations_std": violations.std(),
        "goal_reached_rate": np.mean([m.goal_reached.double().mean().item() for m in metrics]),
        "final_goal_distance_mean": np.mean([m.goal_distances.mean().item() for m in metrics]),
        "min_distance": min(m.min_distance for m in metrics),
    }


def policy_actions(policy: TensorDictModuleBase, task: UnicycleNavigationClass) -> torch.Tensor:
    """Deterministic controls [I, K, N, 2] of ``policy`` on the task's I fixed instances, one batched env."""
    env = task.get_env_fun(
        num_envs=len(task.config["instance_seeds"]), continuous_actions=True, seed=0, device="cpu"
    )()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(max_steps=task.config["max_steps"], policy=policy)
    env.close()
    return rollout[GROUP, "action"].to(DTYPE)


class TrainingDiverged(RuntimeError):
    """A MAPPO update left non-finite values in the policy's parameters; ``rows`` is the
    evaluation curve up to the last finite policy."""

    def __init__(self, message: str, rows: list[dict]):
        super().__init__(message)
        self.rows = rows


class IterationEvaluator(Callback):
    """Scores the deterministic policy on the evaluation instances before training and after
    every training iteration (on_train_end runs once per group, and there is one group).
    Raises TrainingDiverged when an iteration left the policy non-finite (VMAS would otherwise
    stop on a NaN action, with no word of the iteration or of the curve so far)."""

    def __init__(self, task: UnicycleNavigationClass, frames_per_iteration: int):
        super().__init__()
        self.task = task
        self.frames_per_iteration = frames_per_iteration
        self.rows: list[dict] = []
        self.plans: list[Plan] = []

    def on_setup(self):
        self._evaluate()

    def on_train_end(self, training_td, group: str):
        self._evaluate()

    def _evaluate(self):
        iteration = len(self.rows)
        broken = [name for name, value in self.experiment.policy.named_parameters() if not torch.isfinite(value).all()]
        if broken:
            last = f"; the last finite policy, iteration {iteration - 1}, cost / L^2 {self.rows[-1]['normalized_cost_mean']:.4g}" if self.rows else ""
            raise TrainingDiverged(
                f"MAPPO training diverged: after iteration {iteration} the policy's parameters "
                f"{', '.join(broken[:3])}{', ...' if len(broken) > 3 else ''} hold NaN or inf{last}",
                list(self.rows),
            )
        self.plans = instance_plans(self.task, policy_actions(self.experiment.policy, self.task))
        self.rows.append(
            {
                "method": "attention_gain",
                "iteration": iteration,
                "frames": iteration * self.frames_per_iteration,
                **scores(self.plans),
            }
        )


def experiment_config(settings: Settings, folder: str, horizon: int) -> ExperimentConfig:
    config = ExperimentConfig.get_from_yaml()
    config.max_n_iters = settings.iterations
    config.max_n_frames = None
    config.on_policy_n_envs_per_worker = settings.envs
    config.on_policy_collected_frames_per_batch = settings.envs * horizon
    config.on_policy_n_minibatch_iters = settings.epochs
    config.on_policy_minibatch_size = settings.minibatch_size
    config.lr = settings.lr
    config.gamma = settings.gamma
    # IterationEvaluator scores fixed instances instead of BenchMARL's random test episodes.
    config.evaluation = False
    config.loggers = []
    config.create_json = False
    config.checkpoint_at_end = False
    config.save_folder = folder
    return config


def solve_dp_ilqr(problems: Sequence[tuple[NavigationProblem, float]], budgets: Sequence[int]):
    """DP-iLQR with each iteration budget on every instance: result rows, and the plans of the largest budget."""
    rows = []
    with tqdm(total=len(budgets) * len(problems), desc="DP-iLQR") as progress:
        for budget in sorted(budgets):
            plans, seconds = [], 0.0
            for problem, side in problems:
                result = dp_ilqr(problem, settings=ILQRSettings(max_iterations=budget, tol=ILQR_TOLERANCE))
                plans.append(Plan(problem, side, result.us))
                seconds += result.seconds
                progress.update()
            rows.append(
                {"method": "dp_ilqr", "iteration": budget, "seconds": seconds / len(problems), **scores(plans)}
            )
    return rows, plans


def converged_dp_ilqr(settings: Settings, problems: Sequence[tuple[NavigationProblem, float]]) -> tuple[dict, list[Plan]]:
    """DP-iLQR's result row at the settings' largest iteration budget, and its plans."""
    (row,), plans = solve_dp_ilqr(problems, [max(settings.ilqr_budgets)])
    return row, plans


def solve_bounded_plans(settings: Settings, ilqr_plans: Sequence[Plan]) -> dict:
    """The bounded planner's result row (baselines.bounded_plan): the best plans within the
    game's control bounds, ours' bounds, that L-BFGS-B reaches from DP-iLQR's plans clamped to them."""
    game = GAMES[settings.game]
    results = [
        bounded_plan(plan.problem, game.control_bounds, plan.us)
        for plan in tqdm(ilqr_plans, desc="bounded plan")
    ]
    plans = [Plan(plan.problem, plan.side, result.us) for plan, result in zip(ilqr_plans, results)]
    return {
        "method": "bounded_plan",
        "iteration": float(np.mean([result.iterations for result in results])),
        "seconds": float(np.mean([result.seconds for result in results])),
        "converged_rate": float(np.mean([result.converged for result in results])),
        **scores(plans),
    }


def _save(figure: Figure, path: Path) -> None:
    with atomic_path(path) as partial:
        figure.savefig(partial, dpi=120)


def _write_table(table: pd.DataFrame, path: Path) -> None:
    with atomic_path(path) as partial:
        table.to_csv(partial, index=False)


def _draw_paths(ax, plan: Plan, title: str) -> None:
    xs, goals, d_prox = plan.xs.numpy(), plan.problem.goals.numpy(), plan.problem.d_prox
    for i in range(xs.shape[1]):
        (line,) = ax.plot(xs[:, i, 0], xs[:, i, 1], lw=1.5)
        ax.plot(*xs[0, i, :2], "o", ms=3, color=line.get_color())
        ax.add_patch(Circle(xs[-1, i, :2], 0.5 * d_prox, color="grey", alpha=0.5))
    ax.plot(goals[:, 0], goals[:, 1], "x", color="red", ms=7, mew=2)
    half = 0.5 * plan.side + d_prox
    ax.set(xlim=(-half, half), ylim=(-half, half), aspect="equal", title=title, xlabel="x [m]", ylabel="y [m]")


def plot_trajectories(panels: Sequence[tuple[str, Plan]], path: Path) -> None:
    """Per method (row): paths with goals and final discs, distance to goal over time, speed over
    time, and the margin min_j d_ij - d_prox over time (negative inside another robot's disc)."""
    figure = Figure(figsize=(20, 4.5 * len(panels)), layout="constrained")
    for (title, plan), (paths, goal, speed, margin) in zip(panels, figure.subplots(len(panels), 4, squeeze=False)):
        _draw_paths(paths, plan, title)
        time_axis = np.arange(plan.xs.shape[0]) * plan.problem.dt
        nearest = nearest_distances(plan.problem, plan.xs)  # [K + 1, N]
        goal_distance = torch.linalg.vector_norm(plan.xs[..., :2] - plan.problem.goals[:, :2], dim=-1)
        goal.plot(time_axis, goal_distance.numpy(), lw=1)
        goal.axhline(0.1, color="black", ls="--", lw=1)  # trajectory_metrics' goal radius
        goal.set(xlabel="time [s]", ylabel="|p_i - g_i| [m]", title="distance to goal (0.1 m: reached)")
        speed.plot(time_axis, plan.xs[..., 2].numpy(), lw=1)
        speed.set(xlabel="time [s]", ylabel="speed v [m/s]", title="speed")
        margin.plot(time_axis, (nearest - plan.problem.d_prox).numpy(), lw=1)
        margin.axhline(0.0, color="black", ls="--", lw=1)
        margin.set(xlabel="time [s]", ylabel="min_j d_ij - d_prox [m]", title="distance margin to d_prox")
    _save(figure, path)


def plot_comparison(table: pd.DataFrame, bounded: dict, path: Path) -> None:
    figure = Figure(figsize=(7, 4.5), layout="constrained")
    ax = figure.subplots()
    labels = {"attention_gain": "ours: MAPPO training iterations", "dp_ilqr": "DP-iLQR: solver iterations"}
    for method, label in labels.items():
        rows = table[table.method == method]
        mean, std = rows.normalized_cost_mean, rows.normalized_cost_std
        ax.plot(rows.iteration, mean, marker=".", label=label)
        ax.fill_between(rows.iteration, (mean - std).clip(lower=1e-3), mean + std, alpha=0.2)
    ax.axhline(bounded["normalized_cost_mean"], color="black", ls=":", label="best plan within ours' control bounds")
    ax.set(xlabel="iteration", ylabel="normalised cost  mean_i J_i / L²", yscale="log")
    ax.legend()
    _save(figure, path)


def _write_json(path: Path, command: str, settings: Settings, **content) -> None:
    record = {"command": command, "seed": settings.seed, "versions": package_versions(), "settings": asdict(settings)}
    write_json(path, {**record, **content})


def mappo_experiment(
    settings: Settings, task: UnicycleNavigationClass, folder: str, callbacks: Sequence[Callback] = ()
) -> Experiment:
    """BenchMARL's MAPPO with attention_gain on ``task``, with the settings of ``Settings``."""
    algorithm = MappoConfig.get_from_yaml()
    # Every robot has its own cost: BenchMARL's shared MAPPO critic gives the whole group one value.
    algorithm.share_param_critic = False
    algorithm.lmbda = settings.lmbda
    algorithm.scale_mapping = f"biased_softplus_{settings.exploration_scale}"
    model = AttentionGainConfig.get_from_yaml()
    model.learn_scale = settings.learn_scale
    schedule = lr_decay_callbacks(settings.iterations, settings.lr_final_fraction, settings.lr_decay_start)
    return Experiment(
        task=task,
        algorithm_config=algorithm,
        model_config=model,
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=settings.seed,
        config=experiment_config(settings, folder, task.config["max_steps"]),
        callbacks=[*callbacks, *schedule],
    )


def game_config(settings: Settings, n_agents: int = TRAINING_AGENTS) -> dict:
    """The task config of the settings' game, robots and observation (random instances)."""
    config = UnicycleNavigationTask.UNICYCLE_NAVIGATION.get_from_yaml().config
    return {
        **config,
        "n_agents": n_agents,
        "game": settings.game,
        "observe_time": settings.observe_time,
        "observation_frame": settings.observation_frame,
        "comm_radius": settings.comm_radius,
    }


def train(
    settings: Settings, folder: str, n_agents: int = TRAINING_AGENTS
) -> tuple[Experiment, IterationEvaluator]:
    """Trains attention_gain with MAPPO on random instances of ``settings.game`` with
    ``n_agents`` robots, scoring it on the evaluation instances after every iteration. Each
    evaluator row after iteration i also holds the TrainingTrace of that iteration (its batch's
    exploration scale and sampled reward, the critic's explained variance, PPO's clipped
    fraction); NaN before training."""
    training_task = UnicycleNavigationTask.UNICYCLE_NAVIGATION.get_task(game_config(settings, n_agents))
    evaluator = IterationEvaluator(
        navigation_task(training_task.config, n_agents, evaluation_seeds(settings.evaluation_instances)),
        settings.envs * training_task.config["max_steps"],
    )
    trace = TrainingTrace()
    experiment = mappo_experiment(settings, training_task, folder, [evaluator, trace])
    experiment.run()
    for row in evaluator.rows:
        trained = row["iteration"] - 1  # the iteration whose training the row scores
        row.update({key: values[trained] if trained >= 0 else math.nan for key, values in trace.series.items()})
    return experiment, evaluator


def backprop_instance(settings: Settings, seed: int, folder: str) -> tuple[dict[int, Plan], Plan]:
    """The authors' protocol on one instance: a fresh ours (BenchMARL's actor for MAPPO) trained
    on that instance alone by Adam on its cost, differentiated through the known dynamics and
    cost (the deterministic controls, bounds * tanh(loc), rolled out from its start). Returns the
    plans by iteration (0, ``backprop_eval_every``, ... and the last), and the policy's own
    deterministic plan in the VMAS env after training (the same controls, a check)."""
    task = navigation_task(game_config(settings), TRAINING_AGENTS, [seed])
    problem, side = task_instance(task.config, seed)
    game, horizon = GAMES[settings.game], task.config["max_steps"]
    options = observation_options(settings.observation_frame, problem)
    experiment = mappo_experiment(settings, task, folder)
    actor = next(m for m in experiment.policy.modules() if isinstance(m, AttentionGain))
    bounds = torch.tensor(game.control_bounds, dtype=DTYPE)
    goals = problem.goals.unsqueeze(0)

    def controls() -> torch.Tensor:
        x, us = problem.x0.unsqueeze(0), []
        for k in range(horizon):
            observation = observe(x, goals, task.config["comm_radius"], **options)
            if settings.observe_time:
                observation["own_features"] = time_to_go(torch.tensor([k]), horizon, problem.n_agents)
            u = bounds * torch.tanh(actor.feedback(observation)[..., :2].to(DTYPE))
            us.append(u[0])
            x = unicycle_step(x, u, problem.dt)
        return torch.stack(us)  # [K, N, 2]

    optimizer = torch.optim.Adam(actor.parameters(), lr=settings.backprop_lr)
    plans = {}
    for iteration in range(settings.backprop_iterations + 1):
        us = controls()
        if iteration % settings.backprop_eval_every == 0 or iteration == settings.backprop_iterations:
            plans[iteration] = Plan(problem, side, us.detach())
        if iteration == settings.backprop_iterations:
            break
        loss = problem.agent_costs(problem.rollout(us), us).mean() / side**2
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    (played,) = policy_actions(experiment.policy, task)
    experiment.close()
    return plans, Plan(problem, side, played)


def backprop(settings: Settings, results_dir: Path, command: str) -> pd.DataFrame:
    """The authors' protocol as an extra, labelled method (model-based, one policy per
    instance) on compare's evaluation instances, beside converged DP-iLQR; writes
    backprop.csv/png/json."""
    start = time.perf_counter()
    seeds = evaluation_seeds(settings.evaluation_instances)
    per_instance, mismatch = [], 0.0
    for seed in tqdm(seeds, desc="instances (backprop)"):
        with tempfile.TemporaryDirectory() as folder:
            plans, played = backprop_instance(settings, seed, folder)
        per_instance.append(plans)
        mismatch = max(mismatch, (played.us - plans[settings.backprop_iterations].us).abs().max().item())
    iterations = list(per_instance[0])
    rows = [
        {"method": "backprop", "iteration": iteration, **scores([plans[iteration] for plans in per_instance])}
        for iteration in iterations
    ]
    reference, _ = converged_dp_ilqr(settings, [(plans[0].problem, plans[0].side) for plans in per_instance])
    table = pd.DataFrame([*rows, {**reference, "method": "dp_ilqr"}])
    _write_table(table, results_dir / "backprop.csv")
    figure = Figure(figsize=(7, 4.5), layout="constrained")
    ax = figure.subplots()
    ax.plot(iterations, [row["normalized_cost_mean"] for row in rows], marker=".",
            label="ours, per instance, gradients through the known model (the authors' protocol)")
    ax.axhline(reference["normalized_cost_mean"], color="black", ls="--", label="DP-iLQR (converged)")
    ax.set(xlabel="Adam iteration (one rollout each)", ylabel="normalised cost  mean_i J_i / L²", yscale="log",
           title=f"game {settings.game}, 7 robots, {len(seeds)} instances")
    ax.legend(fontsize=8)
    _save(figure, results_dir / "backprop.png")
    _write_json(
        results_dir / "backprop.json",
        command,
        settings,
        instance_seeds=seeds,
        protocol="a fresh policy per instance, trained on that instance by backpropagation through the known dynamics",
        dp_ilqr=reference,
        gap_to_dp_ilqr=_gaps(rows, reference),
        # The VMAS env played with the trained policy gives the plan the training rolled out.
        max_control_mismatch_env_vs_training=mismatch,
        total_seconds=time.perf_counter() - start,
    )
    return table


def compare(settings: Settings, results_dir: Path, policy_dir: Path, command: str) -> pd.DataFrame:
    """Trains the policy (saved as ``<policy_dir>/robots.pt``), runs DP-iLQR on the same
    instances and writes the comparison files."""
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as folder:
        try:
            experiment, evaluator = train(settings, folder)
        except TrainingDiverged as diverged:
            _write_table(pd.DataFrame(diverged.rows), results_dir / DIVERGED_FILES[0])
            _write_json(results_dir / DIVERGED_FILES[1], command, settings, error=str(diverged),
                        training_seconds=time.perf_counter() - start)
            raise
    for name in DIVERGED_FILES:  # a diverged run's files, replaced (--overwrite) by this run's
        (results_dir / name).unlink(missing_ok=True)
    policy_file = export_group_policies(experiment, policy_dir)[GROUP]
    training_seconds = time.perf_counter() - start

    seeds = evaluator.task.config["instance_seeds"]
    problems = [task_instance(evaluator.task.config, seed) for seed in seeds]
    ilqr_rows, ilqr_plans = solve_dp_ilqr(problems, settings.ilqr_budgets)
    bounded = solve_bounded_plans(settings, ilqr_plans)
    table = pd.DataFrame(evaluator.rows + ilqr_rows)
    _write_table(table, results_dir / "comparison.csv")
    plot_comparison(table, bounded, results_dir / "comparison.png")
    plot_trajectories(
        [
            (f"DP-iLQR, budget of {max(settings.ilqr_budgets)} iLQR iterations", ilqr_plans[0]),
            (f"ours, {settings.iterations} training iterations", evaluator.plans[0]),
        ],
        results_dir / "trajectories.png",
    )
    _write_json(
        results_dir / "comparison.json",
        command,
        settings,
        instance_seeds=seeds,
        policy=str(policy_file),
        frames_per_iteration=evaluator.frames_per_iteration,
        training_seconds=training_seconds,
        total_seconds=time.perf_counter() - start,
        final={"attention_gain": evaluator.rows[-1], "dp_ilqr": ilqr_rows[-1], "bounded_plan": bounded},
        gap_to_dp_ilqr=_gaps(evaluator.rows, ilqr_rows[-1]),
        gap_to_bounded_plan=_gaps(evaluator.rows, bounded),
        # DP-iLQR plans are unconstrained; ours is clamped to the game's bounds.
        dp_ilqr_controls_beyond_bounds=_beyond_bounds(ilqr_plans, GAMES[settings.game]),
    )
    return table


def _beyond_bounds(plans: Sequence[Plan], game) -> dict[str, float]:
    """Fraction of the plans' controls beyond the game's bounds, and the largest, per control."""
    us = torch.stack([plan.us for plan in plans]).abs()  # [I, K, N, 2]
    bounds = torch.tensor(game.control_bounds, dtype=us.dtype)
    return {
        "fraction": (us > bounds).any(-1).double().mean().item(),
        "max_acceleration": us[..., 0].max().item(),
        "max_turn_rate": us[..., 1].max().item(),
    }


def _gaps(rows: Sequence[dict], reference: dict) -> dict[str, float]:
    """Ours' relative cost gap to DP-iLQR after iteration 100 (when trained that long), at its
    best iteration and at the end."""
    gap = {row["iteration"]: row["normalized_cost_mean"] / reference["normalized_cost_mean"] - 1 for row in rows}
    named = {"final": gap[max(gap)], "best": min(gap.values()), "best_iteration": min(gap, key=gap.get)}
    return {**({"iteration_100": gap[100]} if 100 in gap else {}), **named}


# The sweep's variants (names say what they set; the rest is ``Settings``), in the order they
# were run on the paper game. Each pins the settings it ran with where Settings' defaults have
# changed since (FIRST_SWEEPS, COMPARE_2026_12_22), so that its command reproduces its files.
# The world-frame ones each change one thing from the one before: every one improved on standing
# still by at most 20% in 20 iterations and most climbed back after 8-15; the learned scale grew
# throughout (the policy's entropy from 0.18 to 0.78 in 16 iterations of world_gamma_1_time),
# hence the fixed-scale ones; then the body frame.
FIRST_SWEEPS = {"lr": 1e-3, "exploration_scale": 0.3, "lmbda": 0.9, "learn_scale": True}
WORLD = {**FIRST_SWEEPS, "observation_frame": "world"}
BODY = {**FIRST_SWEEPS, "observation_frame": "body"}
# compare's settings as chosen from the first sweeps, at BenchMARL's lambda 0.9 (raised to 1 since)
# and with the learned scale (held since)
COMPARE_2026_12_22 = {"lmbda": 0.9, "learn_scale": True}
# compare's settings at lambda 1, with the learned scale (held since)
LEARNED_SCALE = {"learn_scale": True}
SWEEP_VARIANTS = {
    "world_gamma_0.99": {**WORLD, "gamma": 0.99, "observe_time": False},
    "world_gamma_1": {**WORLD, "gamma": 1.0, "observe_time": False},
    "world_gamma_1_time": {**WORLD, "gamma": 1.0, "observe_time": True},
    "world_gamma_1_time_scale_0.1": {**WORLD, "gamma": 1.0, "observe_time": True, "exploration_scale": 0.1},
    "world_gamma_1_time_lr_3e-4": {**WORLD, "gamma": 1.0, "observe_time": True, "lr": 3e-4},
    "world_gamma_1_time_scale_0.1_lr_3e-4": {
        **WORLD, "gamma": 1.0, "observe_time": True, "exploration_scale": 0.1, "lr": 3e-4
    },
    "world_gamma_1_time_fixed_scale_0.3": {**WORLD, "gamma": 1.0, "observe_time": True, "learn_scale": False},
    "world_gamma_1_time_fixed_scale_0.1": {
        **WORLD, "gamma": 1.0, "observe_time": True, "exploration_scale": 0.1, "learn_scale": False
    },
    "body_gamma_1_time": {**BODY, "gamma": 1.0, "observe_time": True},
    "body_gamma_0.99": {**BODY, "gamma": 0.99, "observe_time": False},
    # compare's settings with the communication radius at d_prox (the paper's) and above
    "comm_radius_0.5": {**COMPARE_2026_12_22, "comm_radius": 0.5},
    "comm_radius_1.0": {**COMPARE_2026_12_22, "comm_radius": 1.0},
    "comm_radius_2.0": {**COMPARE_2026_12_22, "comm_radius": 2.0},
    # compare's settings with the scale held at 0.1: in compare the learned scale grows from 0.12
    # to 0.20 over iterations 23-40 while the cost climbs back (sweep_trace_40)
    "fixed_scale_0.1": {**COMPARE_2026_12_22, "learn_scale": False},
    # compare's settings with smaller steps late in training: with the scale held, PPO's clipped
    # fraction still jumps to 10% at iteration 23 and the sampled reward falls after it
    # (sweep_fixed_scale_60), the signature of steps too large for the advantages' noise.
    "lr_decay_0.1": {**COMPARE_2026_12_22, "lr_final_fraction": 0.1},
    "lr_1e-4": {**COMPARE_2026_12_22, "lr": 1e-4},
    # compare's settings with longer credit for the terminal cost; 1.0 is the default since
    "lmbda_0.97": {**LEARNED_SCALE, "lmbda": 0.97},
    "lmbda_1.0": {**LEARNED_SCALE, "lmbda": 1.0},
    # compare's settings (lambda 1) with the scale held at 0.1: in compare_300 the learned scale
    # shrinks from 0.1 to 0.018 while each 50 iterations gain half what the previous 50 did.
    "fixed_scale_0.1_lmbda_1.0": {"lmbda": 1.0, "learn_scale": False},
    # compare's settings (lambda 1) at lr 1e-3: at lambda 0.9 this rate climbed back after a few
    # iterations (the sweeps above), a bias lambda 1 removed; whether larger steps now descend faster.
    "lr_1e-3_lmbda_1.0": {**LEARNED_SCALE, "lmbda": 1.0, "lr": 1e-3},
    # compare's settings (scale held at 0.1 since) with larger or more steps per iteration: held,
    # the curve still slows after 100 iterations (-14.8, -4.7, -2.1, -0.7 per 50 to 300).
    "held_scale_lr_1e-3": {"learn_scale": False, "lr": 1e-3},
    "held_scale_epochs_10": {"learn_scale": False, "epochs": 10},
}
DEFAULT_SWEEP = tuple(SWEEP_VARIANTS)[:4]


def sweep(
    settings: Settings, results_dir: Path, command: str, variants: Sequence[str] = DEFAULT_SWEEP
) -> pd.DataFrame:
    """Short trainings of ``variants`` (names of SWEEP_VARIANTS; ``settings`` otherwise), each
    scored on the evaluation instances beside DP-iLQR's converged plans; writes sweep.csv/png/json."""
    seeds = evaluation_seeds(settings.evaluation_instances)
    config = game_config(settings)
    reference, _ = converged_dp_ilqr(settings, [task_instance(config, seed) for seed in seeds])
    rows = []
    for name in tqdm(variants, desc="variants"):
        changes = SWEEP_VARIANTS[name]
        variant = replace(settings, iterations=settings.sweep_iterations, **changes)
        with tempfile.TemporaryDirectory() as folder:
            _, evaluator = train(variant, folder)
        rows += [{"variant": name, **changes, **row} for row in evaluator.rows]
    table = pd.DataFrame(rows)
    _write_table(table, results_dir / "sweep.csv")

    figure = Figure(figsize=(7, 4.5), layout="constrained")
    ax = figure.subplots()
    for name, curve in table.groupby("variant", sort=False):
        ax.plot(curve.iteration, curve.normalized_cost_mean, marker=".", label=name)
    ax.axhline(reference["normalized_cost_mean"], color="black", ls="--", label="DP-iLQR (converged)")
    ax.set(xlabel="MAPPO iteration", ylabel="normalised cost  mean_i J_i / L²", yscale="log",
           title=f"game {settings.game}, 7 robots, {len(seeds)} evaluation instances")
    ax.legend()
    _save(figure, results_dir / "sweep.png")
    finals = table.groupby("variant", sort=False).last()
    _write_json(
        results_dir / "sweep.json",
        command,
        settings,
        instance_seeds=seeds,
        variants={name: SWEEP_VARIANTS[name] for name in variants},
        frames_per_iteration=settings.envs * config["max_steps"],
        dp_ilqr=reference,
        final={name: {**row.to_dict(), "gap_to_dp_ilqr": row.normalized_cost_mean / reference["normalized_cost_mean"] - 1}
               for name, row in finals.iterrows()},
    )
    print(finals[["normalized_cost_mean", "per_agent_cost_mean", "goal_reached_rate", "violations_mean"]])
    return table


def format_scalability(table: pd.DataFrame) -> str:
    """Ours, DP-iLQR and the bounded planner per team size; the paper's numbers beside the per-agent cost, their scale."""

    def pm(mean, std, digits):
        return f"{mean:.{digits}f} ± {std:.{digits}f}"

    lines = [
        f"{'robots':>6} | {'method':>8} | {'cost / L²':>15} | {'per-agent cost':>17} | {'violations':>13} | "
        f"{'goals reached':>13} | {'paper (per agent)':>17}",
        "-" * 108,
    ]
    for row in table.itertuples():
        paper = PAPER_SCALABILITY.get(row.n_agents) if row.method == "attention_gain" else None
        lines.append(
            f"{row.n_agents:>6} | {METHOD_LABELS[row.method]:>8} | "
            f"{pm(row.normalized_cost_mean, row.normalized_cost_std, 2):>15} | "
            f"{pm(row.per_agent_cost_mean, row.per_agent_cost_std, 0):>17} | "
            f"{pm(row.violations_mean, row.violations_std, 1):>13} | {row.goal_reached_rate:>12.0%} | "
            f"{pm(*paper, 0) if paper else '':>17}"
        )
    lines.append(
        "(paper: Table scalability, mean_i J_i per instance (the authors' scalability_table.py), ours retrained "
        "from scratch on each instance: another protocol)"
    )
    return "\n".join(lines)


def _size_rows(settings: Settings, plans: Sequence[Plan]) -> list[dict]:
    """Ours' row on its plans for one team size, and the rows of DP-iLQR and of the bounded
    planner on the same instances."""
    n_agents, side = plans[0].problem.n_agents, plans[0].side
    ilqr_row, ilqr_plans = converged_dp_ilqr(settings, [(plan.problem, plan.side) for plan in plans])
    return [
        {"method": "attention_gain", "n_agents": n_agents, "arena_side": side, **scores(plans)},
        {**ilqr_row, "n_agents": n_agents, "arena_side": side},
        {**solve_bounded_plans(settings, ilqr_plans), "n_agents": n_agents, "arena_side": side},
    ]


def _write_scalability(
    rows: list[dict], panels: Sequence[Plan], stem: str, results_dir: Path, command: str, settings: Settings, **record
) -> pd.DataFrame:
    table = pd.DataFrame(rows)
    _write_table(table, results_dir / f"{stem}.csv")
    print(format_scalability(table))
    columns = 2 if len(panels) > 1 else 1
    rows_of_panels = math.ceil(len(panels) / columns)
    figure = Figure(figsize=(6 * columns, 6 * rows_of_panels), layout="constrained")
    for ax, plan in zip(figure.subplots(rows_of_panels, columns, squeeze=False).flat, panels):
        _draw_paths(ax, plan, f"{plan.problem.n_agents} robots")
    _save(figure, results_dir / f"{stem}.png")
    _write_json(results_dir / f"{stem}.json", command, settings, rows=rows, paper=PAPER_SCALABILITY, **record)
    return table


def saved_policy_plans(
    policy_file: Path, settings: Settings, n_agents: int, seeds: Sequence[int], scratch: Path
) -> list[Plan]:
    """The deterministic plans of the policy saved in ``policy_file``, played by ``n_agents``
    robots on the instances ``seeds``.

    Its parameters do not depend on the number of robots: policy_io rebuilds BenchMARL's policy
    module for the new group size (an experiment that is never run) and loads the state_dict. The
    game must be the policy's own (its task config)."""
    loaded = load_group_policy(
        policy_file,
        group=GROUP,
        expected_task=TASK_NAME,
        task_overrides={"n_agents": n_agents, "instance_seeds": list(seeds)},
        scratch=scratch,
    )
    try:
        if loaded.task_config["game"] != settings.game:
            raise ValueError(
                f"{policy_file} plays game {loaded.task_config['game']!r}, expected {settings.game!r} (--game)"
            )
        task = loaded.experiment.task
        return instance_plans(task, policy_actions(loaded.policy, task))
    finally:
        loaded.experiment.close()


def scalability(settings: Settings, results_dir: Path, policy_dir: Path, command: str) -> pd.DataFrame:
    """Protocol (a): the saved 7-robot policy, unchanged, for every number of robots beside
    DP-iLQR on the same instances; writes scalability.csv/png/json."""
    policy_file = policy_dir / f"{GROUP}.pt"
    seeds = evaluation_seeds(settings.scalability_instances)
    rows, panels = [], []
    with tempfile.TemporaryDirectory() as folder:
        for n_agents in tqdm(settings.scalability_agents, desc="robots"):
            plans = saved_policy_plans(policy_file, settings, n_agents, seeds, Path(folder))
            rows += _size_rows(settings, plans)
            if n_agents != TRAINING_AGENTS:  # Fig. scalability shows the robots it was not trained on
                panels.append(plans[0])
    return _write_scalability(
        rows, panels, "scalability", results_dir, command, settings,
        protocol="the 7-robot policy transferred unchanged to every team size",
        instance_seeds=seeds, policy=str(policy_file),
    )


def scalability_per_size(
    settings: Settings, results_dir: Path, policy_dir: Path, command: str, resume: bool = False
) -> pd.DataFrame:
    """Protocol (b), the paper's: a policy trained for each team size (``settings.iterations``
    MAPPO iterations each, saved as ``<policy_dir>/per_size/<N>_robots/robots.pt`` with its
    training record ``training.json``), played on the evaluation instances of that size beside
    DP-iLQR; writes scalability_per_size.csv/png/json. (The paper trains per instance; here one
    policy serves every instance of a size.)

    The sizes take hours together, more than a session may have: with ``resume``, a size whose
    policy and record a stopped run left (with the same settings) is played, not retrained."""
    seeds = evaluation_seeds(settings.scalability_instances)
    per_size = replace(settings, evaluation_instances=settings.scalability_instances)
    rows, panels, policies, seconds = [], [], {}, {}
    with tempfile.TemporaryDirectory() as scratch:
        for n_agents in tqdm(settings.scalability_agents, desc="robots"):
            folder = per_size_dir(policy_dir, n_agents)
            policy_file = folder / f"{GROUP}.pt"
            if resume and policy_file.exists():
                seconds[n_agents] = trained_size_record(folder, settings)["training_seconds"]
            else:
                start = time.perf_counter()
                with tempfile.TemporaryDirectory() as training_folder:
                    experiment, evaluator = train(per_size, training_folder, n_agents)
                    export_group_policies(experiment, folder)
                seconds[n_agents] = time.perf_counter() - start
                _write_json(
                    folder / TRAINING_RECORD, command, settings, n_agents=n_agents, training_seconds=seconds[n_agents],
                    frames=experiment.total_frames, iterations=experiment.n_iters_performed, curve=evaluator.rows,
                )
            policies[n_agents] = str(policy_file)
            plans = saved_policy_plans(policy_file, settings, n_agents, seeds, Path(scratch))
            rows += _size_rows(settings, plans)
            panels.append(plans[0])
    return _write_scalability(
        rows, panels, "scalability_per_size", results_dir, command, settings,
        protocol=f"a policy trained per team size, {settings.iterations} MAPPO iterations each",
        instance_seeds=seeds, policies=policies, training_seconds=seconds,
    )


def trained_size_record(folder: Path, settings: Settings) -> dict:
    """The training record a per-size run left in ``folder``, checked to belong to ``settings``."""
    path = folder / TRAINING_RECORD
    if not path.is_file():
        raise FileNotFoundError(
            f"{folder} holds {GROUP}.pt but not {TRAINING_RECORD}, so it is not a finished size of a per-size "
            "run; pass --overwrite instead of --resume to retrain it"
        )
    record = json.loads(path.read_text())
    expected = json.loads(json.dumps(asdict(settings)))
    differing = sorted(
        key for key in (expected.keys() | record["settings"].keys()) - NOT_IN_A_SIZES_TRAINING
        if record["settings"].get(key) != expected.get(key)
    )
    if differing:
        raise ValueError(
            f"{path} was trained with other settings ({', '.join(differing)}: "
            f"{[record['settings'].get(key) for key in differing]}, expected {[expected.get(key) for key in differing]}); "
            "resume only with the stopped run's options, or pass --overwrite to retrain"
        )
    return record


def per_size_dir(policy_dir: Path, n_agents: int) -> Path:
    return policy_dir / "per_size" / f"{n_agents}_robots"


def default_dirs(game: str, quick: bool) -> tuple[Path, Path]:
    """The results and policy folders, one per game: --quick's are quick/ subfolders of the full run's."""
    subfolder = Path(game) / ("quick" if quick else "")
    return RESULTS / subfolder, POLICIES / subfolder


def main(argv: Sequence[str]) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("experiment", choices=tuple(OUTPUT_FILES))
    parser.add_argument(
        "--game", choices=sorted(GAMES), help=f"the game, and the default folders' subfolder (default {FULL.game})"
    )
    parser.add_argument("--quick", action="store_true", help="small setting for CI, under results/navigation/<game>/quick/")
    parser.add_argument("--results-dir", type=Path, help="default results/navigation/<game>[/quick]")
    parser.add_argument("--policy-dir", type=Path, help=f"default policies/navigation/<game>[/quick]; file {GROUP}.pt")
    parser.add_argument("--seed", type=int, default=FULL.seed)
    parser.add_argument(
        "--iterations",
        type=int_at_least(1),
        help="training iterations (MAPPO; per variant for sweep; Adam per instance for backprop; default: the setting's)",
    )
    parser.add_argument(
        "--variants", nargs="+", choices=list(SWEEP_VARIANTS), default=list(DEFAULT_SWEEP), help="sweep: the variants"
    )
    parser.add_argument(
        "--lr-final-fraction", type=float, help="MAPPO's last learning rate over its first (linear decay; default 1, constant)"
    )
    parser.add_argument(
        "--lr-decay-from-iteration", type=int_at_least(0),
        help="training iterations at the constant rate before that decay begins (default 0)",
    )
    parser.add_argument("--overwrite", action="store_true", help="replace the files of an earlier run")
    parser.add_argument(
        "--resume",
        action="store_true",
        help="scalability-per-size: play the sizes a stopped run with the same options trained, train the rest",
    )
    args = parser.parse_args(argv)
    if args.resume and (args.experiment != "scalability-per-size" or args.overwrite):
        parser.error("--resume is an option of scalability-per-size alone, and not with --overwrite")
    # Options that an experiment would not read are refused rather than ignored.
    given = {"--lr-final-fraction": args.lr_final_fraction is not None,
             "--lr-decay-from-iteration": args.lr_decay_from_iteration is not None,
             "--iterations": args.iterations is not None}
    refuse_unread_options(parser, given, EXPERIMENTS_READING, [args.experiment], "experiments")
    settings = replace(QUICK if args.quick else FULL, seed=args.seed)
    if args.iterations is not None:
        settings = replace(
            settings, iterations=args.iterations, sweep_iterations=args.iterations, backprop_iterations=args.iterations
        )
    if args.game is not None:
        settings = replace(settings, game=args.game)
    # sweep trains each variant for sweep_iterations, the others for iterations (equal with --iterations)
    run_length = settings.sweep_iterations if args.experiment == "sweep" else settings.iterations
    check_decay_arguments(parser, args.lr_final_fraction, "--lr-decay-from-iteration", args.lr_decay_from_iteration,
                          run_length, "the training iterations")
    if args.lr_final_fraction is not None:
        settings = replace(settings, lr_final_fraction=args.lr_final_fraction)
    if args.lr_decay_from_iteration is not None:
        settings = replace(settings, lr_decay_start=args.lr_decay_from_iteration)
    default_results, default_policies = default_dirs(settings.game, args.quick)
    results_dir = args.results_dir or default_results
    policy_dir = args.policy_dir or default_policies
    try:
        claim_output_dir(results_dir, args.overwrite, OUTPUT_FILES[args.experiment])
        if args.experiment == "compare":
            claim_output_dir(policy_dir, args.overwrite, [f"{GROUP}.pt"])
        if args.experiment == "scalability-per-size" and not args.resume:
            for n_agents in settings.scalability_agents:
                claim_output_dir(per_size_dir(policy_dir, n_agents), args.overwrite, [f"{GROUP}.pt"])
    except OutputExistsError as error:
        parser.error(str(error))
    command = shlex.join(["python", "-m", __spec__.name, *argv])
    if args.experiment == "sweep":
        sweep(settings, results_dir, command, args.variants)
    elif args.experiment == "backprop":
        backprop(settings, results_dir, command)
    elif args.experiment == "scalability-per-size":
        scalability_per_size(settings, results_dir, policy_dir, command, resume=args.resume)
    else:
        run = {"compare": compare, "scalability": scalability}
        run[args.experiment](settings, results_dir, policy_dir, command)


if __name__ == "__main__":
    main(sys.argv[1:])
