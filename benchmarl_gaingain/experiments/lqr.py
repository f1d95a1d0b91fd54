"""Distributed linear quadratic regulation (paper Section ``subsec:lqr_results``).

    OMP_NUM_THREADS=1 python -m benchmarl_gaingain.experiments.lqr [--quick] [--seed S] [--out results/lqr] [--overwrite]

On one game instance (``conf/task/gaingain/lqr_game.yaml``: N = 5, K = 30, instance_seed 0):

1. centralized LQR: the backward Riccati recursion, full state, no graph constraint;
2. zeroth-order: Furieri, Zheng and Kamgarpour (L4DC 2020), gains restricted to the known
   graph, two-point estimator, cost against gradient iterations;
3. ours, known graph: ``attention_gain`` trained model-free with BenchMARL's MAPPO on the VMAS
   game (``tasks/lqr_game.py``), observing the instance's W(k);
4. ours, proximity graph: the same, observing |x_i - x_j| < 0.2 instead.

LQR and zeroth-order costs on the curves are exact expectations (``LqrInstance.expected_cost``);
ours are means over evaluation episodes of the VMAS game with deterministic actions. Every
evaluation of every method plays the same episodes (one seed; the shared VMAS RNG is restored
afterwards so that training episodes do not repeat), and the final LQR and zeroth-order gains
play them too, so the summary's gaps compare the four methods on identical episodes.

MAPPO settings. BenchMARL's defaults (6000 frames per iteration, 45 epochs x 15 minibatches,
about a minute per iteration here) are sized for long games with many agents. Here one
iteration collects exactly one 30-step episode in each of ``episodes_per_batch`` vectorised
envs and runs ``epochs`` passes of ``minibatches`` minibatches over it. Other choices:

- one parameter set per agent (``share_policy_params=False``): each agent is its own team
  with its own theta_i, as in the paper, and the agents differ (b_i spans [0.02, 0.81] on
  this instance) while nothing in their observations tells them apart;
- gamma = 1: the game's cost is an undiscounted sum over a horizon that ends in a true
  termination;
- a plain Gaussian around the gain form (no tanh squashing, which would multiply the gains by
  u_range = 10), with initial exploration scale 0.05 since the game's actions are of order 0.1;
- the critic is BenchMARL's MLP on the task's global state (all states and k / K).

Writes ``curves.csv`` (method, iteration, cost, seed, episodes = training episodes used so
far), ``summary.json`` and ``cost_vs_iteration.png`` to ``--out``: by default ``results/lqr/``,
and ``results/lqr/quick/`` with ``--quick``, so that a smoke run never replaces the full
results. Files of an earlier run are replaced only with ``--overwrite``.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence

import numpy as np
import torch
from benchmarl.algorithms import MappoConfig
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.experiment.callback import Callback
from benchmarl.models import MlpConfig
from matplotlib.figure import Figure
from tensordict import TensorDictBase
from torchrl.envs import Compose, EnvBase, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tqdm import tqdm
from vmas.simulator.environment.environment import Environment

from benchmarl_gaingain.baselines.lqr import solve_finite_horizon_lqr
from benchmarl_gaingain.baselines.lqr_instance import LqrInstance
from benchmarl_gaingain.baselines.zeroth_order import zeroth_order_distributed_lqr
from benchmarl_gaingain.models import AttentionGainConfig
from benchmarl_gaingain.output_files import atomic_path, claim_output_dir, int_at_least, OutputExistsError, write_json
from benchmarl_gaingain.tasks.lqr_game import game_instance
from benchmarl_gaingain.tasks.registry import GainGainClass, GainGainTask, STATE
from benchmarl_gaingain.versions import package_versions

GROUP = "agents"
RESULTS = Path("results/lqr")
OUTPUT_FILES = ("curves.csv", "summary.json", "cost_vs_iteration.png")
EVALUATION_SEED = 2**31 - 1  # away from the small training seeds
METHODS = {
    "centralized_lqr": "centralized LQR",
    "zeroth_order": "zeroth-order (Furieri et al.)",
    "ours_known": "ours, known graph",
    "ours_proximity": "ours, proximity graph",
}
DISTRIBUTED = ("zeroth_order", "ours_known", "ours_proximity")


@dataclasses.dataclass(frozen=True)
class Settings:
    zo_iterations: int
    zo_eval_every: int
    rl_iterations: int
    rl_eval_every: int
    episodes_per_batch: int
    epochs: int
    minibatches: int
    evaluation_episodes: int
    # The same at every scale:
    zo_step_size: float = 0.1
    zo_smoothing_radius: float = 0.05
    lr: float = 5e-3  # 60-iteration probes on the known graph: cost 0.158 at 5e-3, 0.162 at 2e-3
    lmbda: float = 0.95
    scale_mapping: str = "biased_softplus_0.05_0.0001"  # initial scale 0.05, floor 1e-4


SETTINGS = {
    # The paper runs the zeroth-order method past 60000 iterations.
    "full": Settings(
        zo_iterations=100_000, zo_eval_every=1000, rl_iterations=1000, rl_eval_every=10,
        episodes_per_batch=25, epochs=5, minibatches=2, evaluation_episodes=1000,
    ),
    "quick": Settings(
        zo_iterations=2000, zo_eval_every=200, rl_iterations=4, rl_eval_every=2,
        episodes_per_batch=10, epochs=2, minibatches=1, evaluation_episodes=100,
    ),
}


@dataclasses.dataclass
class MethodRun:
    iterations: List[int]
    costs: List[float]
    training_episodes_per_iteration: int
    evaluation_costs: np.ndarray  # per evaluation episode, final policy
    details: dict


@contextlib.contextmanager
def vmas_random_state_kept():
    """All VMAS envs share one RNG state, so seeding an evaluation env would rewind the
    training env's episode stream; this puts the shared state back afterwards."""
    saved = list(Environment.vmas_random_state)
    try:
        yield
    finally:
        Environment.vmas_random_state[:] = saved


def episode_costs(env: EnvBase, policy: Callable, horizon: int) -> np.ndarray:
    """Game cost of each env's evaluation episode under ``policy`` (deterministic actions)."""
    with vmas_random_state_kept(), set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        env.set_seed(EVALUATION_SEED)
        rollout = env.rollout(horizon, policy, break_when_any_done=False)
    # stage_cost is the team's, repeated for every agent: [envs, K, agents, 1]
    return rollout["next", GROUP, "info", "stage_cost"][..., 0, 0].sum(-1).double().numpy()


class LinearFeedback:
    """u(k) = -gains[k] x(k) from the task's global state [x, k / K]: how the centralized and
    zeroth-order gains play the VMAS game."""

    def __init__(self, gains: np.ndarray, n_agents: int):
        self.gains = torch.tensor(gains)  # [K, N U, N X]
        self.n_agents = n_agents

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        state = tensordict.get(STATE).double()
        step = (state[..., -1] * self.gains.shape[0]).round().long()
        action = -torch.einsum("...ux,...x->...u", self.gains[step], state[..., :-1])
        return tensordict.set((GROUP, "action"), action.unflatten(-1, (self.n_agents, -1)).float())


def play_linear_gains(task: GainGainClass, instance: LqrInstance, gains: np.ndarray, n_episodes: int) -> np.ndarray:
    env = task.get_env_fun(num_envs=n_episodes, continuous_actions=True, seed=EVALUATION_SEED, device="cpu")()
    env = TransformedEnv(env, Compose(*task.get_env_transforms(env)))
    return episode_costs(env, LinearFeedback(gains, instance.n_agents), instance.horizon)


class GameCostCurve(Callback):
    """Game cost of the deterministic policy on the evaluation episodes before training,
    every ``every`` iterations and after the last one."""

    def __init__(self, every: int, iterations: int, horizon: int):
        super().__init__()
        self.every, self.iterations, self.horizon = every, iterations, horizon
        self.iterations_done: List[int] = []
        self.costs: List[np.ndarray] = []

    def _evaluate(self, iterations_done: int):
        self.iterations_done.append(iterations_done)
        self.costs.append(episode_costs(self.experiment.test_env, self.experiment.policy, self.horizon))

    def on_setup(self):
        self._evaluate(0)

    def on_train_end(self, training_td: TensorDictBase, group: str):
        done = self.experiment.n_iters_performed + 1
        if done % self.every == 0 or done == self.iterations:
            self._evaluate(done)


def lqr_task(graph: str) -> GainGainClass:
    task = GainGainTask.LQR_GAME.get_from_yaml()
    task.config["graph"] = graph
    return task


def run_centralized(task: GainGainClass, instance: LqrInstance, settings: Settings) -> MethodRun:
    solution = solve_finite_horizon_lqr(instance)
    return MethodRun(
        iterations=[0, max(settings.zo_iterations, settings.rl_iterations)],
        costs=[solution.expected_cost] * 2,
        training_episodes_per_iteration=0,
        evaluation_costs=play_linear_gains(task, instance, solution.gains, settings.evaluation_episodes),
        details=dict(final_cost=solution.expected_cost, cost="exact expectation"),
    )


def run_zeroth_order(task: GainGainClass, instance: LqrInstance, settings: Settings, seed: int) -> MethodRun:
    result = zeroth_order_distributed_lqr(
        instance,
        smoothing_radius=settings.zo_smoothing_radius,
        step_size=settings.zo_step_size,
        iterations=settings.zo_iterations,
        estimator="two_point",
        directions_per_step=1,
        rollouts_per_step=1,
        eval_every=settings.zo_eval_every,
        seed=seed,
    )
    return MethodRun(
        iterations=result.history_iterations.tolist(),
        costs=result.history_costs.tolist(),
        training_episodes_per_iteration=2,  # J(K + U) and J(K - U), one episode each
        evaluation_costs=play_linear_gains(task, instance, result.gains, settings.evaluation_episodes),
        details=dict(
            final_cost=result.final_cost, cost="exact expectation", diverged_at=result.diverged_at,
            iterations=settings.zo_iterations, estimator="two_point", step_size=settings.zo_step_size,
            smoothing_radius=settings.zo_smoothing_radius,
        ),
    )


def run_attention_gain(graph: str, settings: Settings, seed: int) -> MethodRun:
    task = lqr_task(graph)
    horizon = task.config["max_steps"]
    frames = settings.episodes_per_batch * horizon
    config = ExperimentConfig.get_from_yaml()
    config.max_n_iters = settings.rl_iterations
    config.max_n_frames = None
    config.share_policy_params = False
    config.gamma = 1.0
    config.lr = settings.lr
    config.on_policy_collected_frames_per_batch = frames
    config.on_policy_n_envs_per_worker = settings.episodes_per_batch
    config.on_policy_n_minibatch_iters = settings.epochs
    config.on_policy_minibatch_size = frames // settings.minibatches
    config.evaluation = False  # GameCostCurve evaluates the game cost instead
    config.evaluation_episodes = settings.evaluation_episodes  # sets the size of test_env
    config.render = False
    config.loggers = []
    config.create_json = False
    config.checkpoint_at_end = False
    algorithm = MappoConfig.get_from_yaml()
    algorithm.use_tanh_normal = False
    algorithm.scale_mapping = settings.scale_mapping
    algorithm.lmbda = settings.lmbda
    curve = GameCostCurve(settings.rl_eval_every, settings.rl_iterations, horizon)
    with tempfile.TemporaryDirectory() as save_folder:  # BenchMARL's run folder holds nothing we keep
        config.save_folder = save_folder
        Experiment(
            task=task,
            algorithm_config=algorithm,
            model_config=AttentionGainConfig.get_from_yaml(),
            critic_model_config=MlpConfig.get_from_yaml(),
            seed=seed,
            config=config,
            callbacks=[curve],
        ).run()
    return MethodRun(
        iterations=curve.iterations_done,
        costs=[float(c.mean()) for c in curve.costs],
        training_episodes_per_iteration=settings.episodes_per_batch,
        evaluation_costs=curve.costs[-1],
        details=dict(
            final_cost=float(curve.costs[-1].mean()), cost="mean over the evaluation episodes",
            graph=graph, iterations=settings.rl_iterations,
        ),
    )


def paired_gap(costs: np.ndarray, reference: np.ndarray) -> Dict[str, float]:
    """mean(costs - reference) / mean(reference) over the same episodes, with the standard
    error of the paired differences."""
    difference = costs - reference
    scale = reference.mean()
    return {
        "gap": float(difference.mean() / scale),
        "standard_error": float(difference.std(ddof=1) / np.sqrt(len(difference)) / scale),
    }


def plot(runs: Dict[str, MethodRun], path: Path, n_evaluation_episodes: int):
    figure = Figure(figsize=(7, 4.5))
    ax = figure.subplots()
    ax.axhline(runs["centralized_lqr"].costs[0], color="black", linestyle="--", label=METHODS["centralized_lqr"])
    for method in DISTRIBUTED:
        run = runs[method]
        # log axis: the iterate before any update is drawn at iteration 1
        ax.plot([max(i, 1) for i in run.iterations], run.costs, marker=None if method == "zeroth_order" else ".",
                label=METHODS[method])
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("iteration (zeroth-order: gradient steps; ours: MAPPO iterations)")
    ax.set_ylabel("game cost")
    ax.set_title(
        f"Distributed LQR, N = 5, K = 30; LQR and zeroth-order exact, ours mean of "
        f"{n_evaluation_episodes} episodes",
        fontsize=9,
    )
    ax.legend()
    figure.tight_layout()
    with atomic_path(path) as partial:
        figure.savefig(partial, dpi=150)


def default_out(quick: bool) -> Path:
    return RESULTS / ("quick" if quick else "")


def main(argv: Optional[Sequence[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny iteration counts (a smoke run), into results/lqr/quick")
    parser.add_argument("--seed", type=int, default=0, help="seed of training and of the zeroth-order method")
    parser.add_argument("--out", type=Path, help="default results/lqr, with --quick results/lqr/quick")
    parser.add_argument("--overwrite", action="store_true", help="replace the files of an earlier run in --out")
    parser.add_argument("--rl-iterations", type=int_at_least(1), help="MAPPO iterations, instead of the scale's")
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    out = args.out or default_out(args.quick)
    try:
        claim_output_dir(out, args.overwrite, OUTPUT_FILES)
    except OutputExistsError as error:
        parser.error(str(error))
    torch.set_num_threads(1)
    started = time.perf_counter()
    settings = SETTINGS["quick" if args.quick else "full"]
    if args.rl_iterations is not None:
        settings = dataclasses.replace(settings, rl_iterations=args.rl_iterations)

    task = lqr_task("known")
    instance = game_instance(
        task.config["max_steps"],
        n_agents=task.config["n_agents"],
        instance_seed=task.config["instance_seed"],
        agent_state_dim=task.config["agent_state_dim"],
        agent_action_dim=task.config["agent_action_dim"],
    )
    runs: Dict[str, MethodRun] = {}
    progress = tqdm(METHODS, desc="methods")
    for method in progress:
        progress.set_description(METHODS[method])
        method_started = time.perf_counter()
        if method == "centralized_lqr":
            runs[method] = run_centralized(task, instance, settings)
        elif method == "zeroth_order":
            runs[method] = run_zeroth_order(task, instance, settings, args.seed)
        else:
            runs[method] = run_attention_gain(method.removeprefix("ours_"), settings, args.seed)
        runs[method].details["wall_time_s"] = time.perf_counter() - method_started

    evaluation = {method: run.evaluation_costs for method, run in runs.items()}
    best_distributed = min(DISTRIBUTED, key=lambda m: evaluation[m].mean())
    for method, run in runs.items():
        run.details["evaluation_episode_cost"] = float(evaluation[method].mean())
        run.details["gap_to_centralized"] = paired_gap(evaluation[method], evaluation["centralized_lqr"])
        run.details["gap_to_best_distributed"] = paired_gap(evaluation[method], evaluation[best_distributed])

    with atomic_path(out / "curves.csv") as partial, open(partial, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["method", "iteration", "cost", "seed", "episodes"])
        for method, run in runs.items():
            for iteration, cost in zip(run.iterations, run.costs):
                writer.writerow([method, iteration, cost, args.seed, iteration * run.training_episodes_per_iteration])
    plot(runs, out / "cost_vs_iteration.png", settings.evaluation_episodes)
    summary = dict(
        command=" ".join(["python -m benchmarl_gaingain.experiments.lqr", *argv]),
        seed=args.seed,
        scale="quick" if args.quick else "full",
        settings=dataclasses.asdict(settings),
        task_config=task.config,
        evaluation=dict(
            episodes=settings.evaluation_episodes,
            seed=EVALUATION_SEED,
            note="evaluation_episode_cost and the gaps are over these episodes, which every method plays",
        ),
        best_distributed=best_distributed,
        methods={method: run.details for method, run in runs.items()},
        wall_time_s=time.perf_counter() - started,
        versions=package_versions(),
    )
    write_json(out / "summary.json", summary)
    print(json.dumps({m: run.details["evaluation_episode_cost"] for m, run in runs.items()}, indent=2))


if __name__ == "__main__":
    main()
