"""Distributed linear quadratic regulation (paper Section ``subsec:lqr_results``).

    OMP_NUM_THREADS=1 python -m benchmarl_gaingain.experiments.lqr [--quick] [--seed S] [--out DIR]
        [--methods ...] [--proximity-game proximity|proximity_paper] [--episode-budget E]
        [--lr LR] [--lr-final-fraction F] [--lr-decay-from-episode E] [--reward-scale R]
        [--hold-exploration-scale S] [--normalise-critic-state] [--gain-layer-width W|none] [--model-based-lr LR] [--overwrite]

One game instance (``conf/task/gaingain/lqr_game.yaml``: N = 5, K = 30, instance_seed 0), played
as two games (``GAMES``) that differ in the communication graph W(k), which both masks the cost
and says whom each agent observes (the paper's rule):

- ``known``: the instance's random sparse W(k), x(0) ~ U[-0.1, 0.1] (the paper's setting);
- ``proximity``: |x_i - x_j| < 0.2 with x(0) ~ U[-1, 1], so that the graph is genuinely sparse
  (its mean edge density is reported). The paper's literal ``proximity_paper`` keeps x(0) in
  [-0.1, 0.1], where the proximity graph is complete at nearly every step (density 1.00 under
  the best linear gain), i.e. it is the complete graph in disguise; ``--proximity-game`` picks it.

Methods (``METHODS``), each judged against the linear reference of its own policy class:

- ``centralized_lqr``: the backward Riccati recursion (full state, no graph);
- ``zeroth_order``: Furieri, Zheng and Kamgarpour (L4DC 2020), time-varying gains masked by
  W(k), two-point estimator (two episodes per iteration);
- ``ours_known``: ``attention_gain`` trained model-free with BenchMARL's MAPPO, time-invariant
  (the paper's policy); its class is the time-invariant gain masked by W(k);
- ``ours_known_time``: the same with ``observe_time`` (k / K in its own token), so its gains
  can vary with time; its class is the time-varying masked gain;
- ``ours_proximity``: the same on the proximity game; its reference is the best linear gain
  masked by the proximity graph of the state, by backpropagation through the known model
  (``lqr_model_based.best_masked_linear_gain``).

The known game's reference lines are the exact expected costs of the best linear gains of each
class (``baselines/constrained_lqr.py``, L-BFGS on the exact cost: local optima where the class
is not convex). Ours is nonlinear: its gains depend on the states and on the neighbour set, and
on the known graph the neighbour set, redrawn at every step, carries some of the time step. So
ours is not confined to the linear class it is compared with, and a negative gap is possible. One evaluation protocol: every method of a game plays the same
``evaluation_episodes`` episodes of the VMAS game (one seed), with deterministic actions, and
every number of the table is a mean over them with its standard error; gaps are paired over
those episodes. Linear methods of the known game also report their exact expectation.

MAPPO settings (``Settings``; chosen by ``lqr_sweep.py``, its tables in ``results/lqr/sweep_known*``).
BenchMARL's defaults (6000 frames per iteration, 45 epochs x 15 minibatches) are sized for long
games with many agents; here one iteration collects one 30-step episode in each of
``episodes_per_batch`` vectorised envs. Other choices:

- one parameter set per agent (``share_policy_params=False``): each agent is its own team with
  its own theta_i, as in the paper, and the agents differ (b_i spans [0.02, 0.81]);
- gamma = 1: the cost is an undiscounted sum over a horizon that ends in a true termination;
- rewards scaled by ``reward_scale`` (stage costs are of order 1e-3, and Adam's epsilon of 1e-6
  would otherwise swamp the gradients), divided by 100 in the proximity game, whose x(0) is 10x
  wider; ``--reward-scale`` changes it. At x1000 the initial policy's returns-to-go (down to
  about -60) saturate BenchMARL's tanh critic within three iterations, and it outputs a
  constant for 20 to over 400 of them, depending on its seed (``lqr_critic_fit.py``); x100
  avoids that. On the proximity game x100
  took the two seeds of four whose critic never fitted from +207% and +639% to +6.5% and +11.5%
  and left the other two within a point; on the known game it did worse on four seeds of four
  (``results/lqr/README.md``). The default stays x1000, the setting of every committed result;
- a plain Gaussian around the gain form (no tanh squashing), with an initial exploration scale
  well below the actions (|u| is about 0.04 here: a scale of 0.05 alone costs more than zero
  control in expectation);
- the critic is BenchMARL's MLP on the task's global state (all states and k / K);
  ``--normalise-critic-state`` divides its states by the initial state bound
  (``Settings.normalise_critic_state``);
- ``--hold-exploration-scale s`` holds ours' exploration scale at s instead of learning it
  from 0.005 (``Settings.learn_scale``; held at 0.01 it gave the lowest mean gap of the
  4000-episode sweeps: ``results/lqr/README.md``);
- ``--lr-final-fraction f`` decays MAPPO's learning rate linearly to f x lr at the last
  iteration (``lr_schedule.LinearLrDecay``; BenchMARL has no schedule); the default keeps it
  constant.

Budgets are counted in training episodes, equal for every learning method (``episode_budget``).

Writes ``curves.csv`` (method, game, iteration, episodes, cost), ``table.csv``,
``summary.json`` and ``cost_vs_episodes.png`` to ``--out``: by default ``results/lqr/``, and
``results/lqr/quick/`` with ``--quick``. Files of an earlier run are replaced only with
``--overwrite``.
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

from benchmarl_gaingain.baselines.constrained_lqr import POLICY_CLASSES, class_optimum
from benchmarl_gaingain.baselines.lqr import solve_finite_horizon_lqr
from benchmarl_gaingain.baselines.zeroth_order import zeroth_order_distributed_lqr
from benchmarl_gaingain.experiments.lqr_model_based import (
    Policy,
    authors_reinforce_loss,
    best_masked_linear_gain,
    episode_costs,
    masked_linear_policy,
    sample_episodes,
    time_varying_linear_policy,
)
from benchmarl_gaingain.lr_schedule import check_decay_arguments, GainReadoutLr, lr_decay_callbacks
from benchmarl_gaingain.models import AttentionGainConfig
from benchmarl_gaingain.models.attention_gain import AttentionGain
from benchmarl_gaingain.output_files import (
    atomic_path, claim_output_dir, int_at_least, OutputExistsError, positive_float, refuse_unread_options, write_json
)
from benchmarl_gaingain.tasks.lqr_game import GameModel
from benchmarl_gaingain.tasks.registry import GainGainClass, GainGainTask, STATE
from benchmarl_gaingain.training_trace import TrainingTrace
from benchmarl_gaingain.versions import package_versions

GROUP = "agents"
RESULTS = Path("results/lqr")
OUTPUT_FILES = ("curves.csv", "table.csv", "summary.json", "cost_vs_episodes.png")
EVALUATION_SEED = 2**31 - 1  # away from the small training seeds
ORACLE_SEED = 1  # the proximity oracle's training episodes

GAMES = {
    "known": dict(graph="known"),
    "proximity": dict(graph="proximity", initial_state_bound=1.0),
    "proximity_paper": dict(graph="proximity", initial_state_bound=0.1),
}
CLASS_LABELS = {
    "time_varying_masked": "time-varying gain masked by W(k)",
    "time_varying_diagonal": "time-varying diagonal gain",
    "time_invariant_masked": "time-invariant gain masked by W(k)",
    "time_invariant_full": "time-invariant full gain",
    "time_invariant_diagonal": "time-invariant diagonal gain",
    "time_invariant_tied": "time-invariant gain shared by own and neighbours' states",
    "proximity_oracle": "best time-invariant gain masked by the proximity graph",
    "zero_control": "zero control",
}


@dataclasses.dataclass(frozen=True)
class Method:
    label: str
    game: str  # "known" or "proximity" (the latter is --proximity-game)
    reference: Optional[str]  # the linear class it is compared with, a key of CLASS_LABELS
    observe_time: bool = False


METHODS = {
    "centralized_lqr": Method("centralized LQR", "known", None),
    "zeroth_order": Method("zeroth-order (Furieri et al.)", "known", "time_varying_masked"),
    "ours_known": Method("ours, known graph", "known", "time_invariant_masked"),
    "ours_known_time": Method("ours, known graph, observes k / K", "known", "time_varying_masked", observe_time=True),
    "ours_proximity": Method("ours, proximity graph", "proximity", "proximity_oracle"),
    # The authors' own training (their code, not the paper's text), labelled as such:
    "backprop": Method("ours, trained through the known model (authors' code)", "known", "time_invariant_masked"),
    "reinforce": Method("ours, authors' REINFORCE (returns not detached)", "proximity", "proximity_oracle"),
    "zeroth_order_authors": Method(
        "zeroth-order, authors' all-positive perturbation", "known", "time_varying_masked"
    ),
}
# The methods that read each method-specific option: ours trained by MAPPO, and by the authors'
# training (which builds ours' actor as MAPPO does, but steps it with its own Adam).
MAPPO_METHODS = ("ours_known", "ours_known_time", "ours_proximity")
MODEL_BASED_METHODS = ("backprop", "reinforce")
METHODS_READING = {
    "--lr": MAPPO_METHODS,
    "--lr-final-fraction": MAPPO_METHODS,
    "--lr-decay-from-episode": MAPPO_METHODS,
    "--reward-scale": MAPPO_METHODS,
    "--hold-exploration-scale": MAPPO_METHODS,
    "--normalise-critic-state": MAPPO_METHODS,
    "--gain-layer-width": MAPPO_METHODS + MODEL_BASED_METHODS,
    "--model-based-lr": MODEL_BASED_METHODS,
}
MAIN_METHODS = ("centralized_lqr", "zeroth_order", "ours_known", "ours_known_time", "ours_proximity", "backprop", "reinforce")


# The lowest exploration scale BenchMARL's biased softplus maps any scale output to.
EXPLORATION_SCALE_FLOOR = 1e-5


def held_scale_mapping(scale: float) -> str:
    """The scale mapping whose value at a scale output of 0 is ``scale``: what ours keeps
    throughout with ``learn_scale=False``."""
    return f"biased_softplus_{scale:g}_{EXPLORATION_SCALE_FLOOR:.5f}"


@dataclasses.dataclass(frozen=True)
class Settings:
    episode_budget: int  # training episodes of every learning method
    zo_eval_every: int  # in iterations
    rl_eval_every: int
    episodes_per_batch: int
    epochs: int
    minibatches: int
    evaluation_episodes: int
    oracle_episodes: int
    # The same at every scale (lqr_sweep.py):
    zo_step_size: float = 0.1
    zo_smoothing_radius: float = 0.05
    # The authors' estimator at their settings (case_1_linear_system.py: r = 0.1, step 1e-5).
    authors_zo_step_size: float = 1e-5
    authors_zo_smoothing_radius: float = 0.1
    # backprop and reinforce: Adam on the same episodes per iteration as MAPPO. The authors run
    # 1e-5 with one episode per iteration for up to 1e6 iterations, over 100x our budget.
    model_based_lr: float = 1e-3
    authors_reinforce_scale: float = 1e-4
    lr: float = 5e-3  # 1e-3 descends about half as fast (sweep_known*)
    # MAPPO's learning rate at the last iteration, as a fraction of lr (linear decay,
    # lr_schedule.LinearLrDecay); 1.0 keeps it constant, BenchMARL's way.
    lr_final_fraction: float = 1.0
    # Training episodes at the constant rate before that decay begins (0: it decays from the
    # first iteration). The constant-rate curve flattens near 12 000 episodes; a decay from the
    # start slowed the whole descent (results/lqr/README.md).
    lr_decay_start_episode: int = 0
    lmbda: float = 0.95
    reward_scale: float = 1000.0
    scale_mapping: str = "biased_softplus_0.005_0.00001"  # initial scale 0.005, floor 1e-5
    # Features of ours' last attention layer (AttentionGainConfig.gain_layer_width). None, the
    # yaml's default, makes it one feature wide here (U X = 1): trained through the known model,
    # ours then stalls 29% above its class optimum, against 5% with 64 features. Under MAPPO, 64
    # diverged at this lr and did worse at 1e-3 (+23% against +18% at 8000 episodes;
    # results/lqr/README.md), so the default stays None.
    gain_layer_width: Optional[int] = None
    # That layer's read-out D_W learns at this fraction of lr (lr_schedule.GainReadoutLr): a gain
    # read out of 64 features moves up to 64 times further per Adam step than one of 1 feature.
    # At 1/8 with 64 features ours never left zero control (D_W starts at zero, and until it
    # moves nothing before it gets a gradient; results/lqr/README.md), so it stays 1.0.
    gain_readout_lr_fraction: float = 1.0
    # Ours learns its exploration scale (eq:stochastic_regulator), or keeps scale_mapping's value
    # at 0 throughout (AttentionGainConfig.learn_scale=False). PPO's clipped ratio bounds how far
    # the mean moves per update relative to the scale, so a scale that shrinks may stall it; the
    # run records the mean scale of every batch (TrainingTrace: details["mean_exploration_scale"]).
    learn_scale: bool = True
    # The game's reward_split (tasks/lqr_game.py): "team" gives every agent c(k) / N, "own_terms"
    # agent i the terms of c(k) with x_i or u_i, which leave the other agents' exploration noise
    # out of its return. Either way the evaluation is on the team cost.
    reward_split: str = "team"
    # The critic reads x / initial_state_bound instead of x (the task's critic_state_scale). On
    # the known game x is about 0.05, where BenchMARL's tanh MLP critic is nearly linear in x:
    # fitted to the initial policy's returns for 400 iterations it explains -0.06 to 0.49 of their
    # spread between states at the same k, against 0.58-0.84 on x / 0.1 (lqr_critic_fit.py).
    # It made the policy no lower in cost (results/lqr/README.md), so it stays off, the setting
    # of every result before it.
    normalise_critic_state: bool = False

    @property
    def rl_iterations(self) -> int:
        return self.episode_budget // self.episodes_per_batch


SETTINGS = {
    # 2000 evaluation episodes take ours about 10 s, as long as 5 training iterations.
    "full": Settings(
        episode_budget=8000, zo_eval_every=200, rl_eval_every=40, episodes_per_batch=25, epochs=5,
        minibatches=2, evaluation_episodes=2000, oracle_episodes=4000,
    ),
    "quick": Settings(
        episode_budget=100, zo_eval_every=10, rl_eval_every=1, episodes_per_batch=25, epochs=2,
        minibatches=1, evaluation_episodes=100, oracle_episodes=200,
    ),
}


@dataclasses.dataclass
class MethodRun:
    iterations: List[int]
    costs: List[float]  # the method's cost at those iterations (see details["curve_cost"])
    episodes_per_iteration: int
    evaluation: Evaluation  # of the final policy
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


@dataclasses.dataclass(frozen=True)
class Evaluation:
    costs: np.ndarray  # game cost of each evaluation episode
    edge_density: float  # fraction of agent pairs linked, over the steps 0..K-1 of all episodes


def evaluate(env: EnvBase, policy: Callable, horizon: int) -> Evaluation:
    """Each env plays its evaluation episode under ``policy`` (deterministic actions)."""
    with vmas_random_state_kept(), set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        env.set_seed(EVALUATION_SEED)
        rollout = env.rollout(horizon, policy, break_when_any_done=False)
    # stage_cost is the team's, repeated for every agent: [envs, K, agents, 1]
    costs = rollout["next", GROUP, "info", "stage_cost"][..., 0, 0].sum(-1).double().numpy()
    return Evaluation(costs, float(rollout[GROUP, "observation", "neighbour_mask"].mean()))


class ModelPolicy:
    """A ``Policy`` of ``lqr_model_based`` (u = f(x, k)) playing the VMAS game, from the task's
    global state [x, k / K]."""

    def __init__(self, policy: Policy, horizon: int, n_agents: int):
        self.policy, self.horizon, self.n_agents = policy, horizon, n_agents

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        state = tensordict.get(STATE).double()
        step = (state[..., -1] * self.horizon).round().long()
        action = self.policy(state[..., :-1], step)
        return tensordict.set((GROUP, "action"), action.unflatten(-1, (self.n_agents, -1)).float())


def lqr_task(
    game: str, observe_time: bool = False, reward_scale: float = 1.0, reward_split: str = "team",
    normalise_critic_state: bool = False,
) -> GainGainClass:
    """The task of ``game``. ``reward_scale`` is meant for x(0) in [-0.1, 0.1]; costs grow with
    the square of the initial spread, so a wider game divides it by the square of the ratio and
    its rewards keep the same size. ``normalise_critic_state`` gives the critic x / the initial
    state bound in place of x."""
    task = GainGainTask.LQR_GAME.get_from_yaml()
    options = dict(GAMES[game], observe_time=observe_time, reward_split=reward_split)
    bound = options.get("initial_state_bound", task.config["initial_state_bound"])
    task.config.update(options, reward_scale=reward_scale / (bound / 0.1) ** 2)
    if normalise_critic_state:
        task.config["critic_state_scale"] = bound
    return task


def game_model(task: GainGainClass) -> GameModel:
    config = task.config
    return GameModel(
        config["graph"], config["proximity_radius"], "cpu", config["max_steps"], n_agents=config["n_agents"],
        instance_seed=config["instance_seed"], agent_state_dim=config["agent_state_dim"],
        agent_action_dim=config["agent_action_dim"], initial_state_bound=config["initial_state_bound"],
    )


def evaluation_env(task: GainGainClass, n_episodes: int) -> EnvBase:
    env = task.get_env_fun(num_envs=n_episodes, continuous_actions=True, seed=EVALUATION_SEED, device="cpu")()
    return TransformedEnv(env, Compose(*task.get_env_transforms(env)))


def play(task: GainGainClass, policy: Policy, n_episodes: int) -> Evaluation:
    horizon, n_agents = task.config["max_steps"], task.config["n_agents"]
    return evaluate(evaluation_env(task, n_episodes), ModelPolicy(policy, horizon, n_agents), horizon)


class GameCostCurve(Callback):
    """Game cost of the deterministic policy on the evaluation episodes before training,
    every ``every`` iterations and after the last one."""

    def __init__(self, every: int, iterations: int, horizon: int):
        super().__init__()
        self.every, self.iterations, self.horizon = every, iterations, horizon
        self.iterations_done: List[int] = []
        self.evaluations: List[Evaluation] = []

    def record(self, iterations_done: int):
        self.iterations_done.append(iterations_done)
        self.evaluations.append(evaluate(self.experiment.test_env, self.experiment.policy, self.horizon))

    def on_setup(self):
        self.record(0)

    def on_train_end(self, training_td: TensorDictBase, group: str):
        done = self.experiment.n_iters_performed + 1
        if done % self.every == 0 or done == self.iterations:
            self.record(done)


def reference_runs(known: GainGainClass, proximity: Optional[GainGainClass], settings: Settings) -> Dict[str, dict]:
    """The reference lines of the known game, and of the proximity game unless it is None, each
    scored on the evaluation episodes."""
    instance = game_model(known).instance
    n = settings.evaluation_episodes
    zero = lambda states, step: torch.zeros_like(states)  # noqa: E731
    references: Dict[str, dict] = {}
    for policy_class in POLICY_CLASSES:
        optimum = class_optimum(instance, policy_class)
        references[policy_class] = dict(
            game="known", exact_cost=optimum.expected_cost, lbfgs_iterations=optimum.iterations,
            lbfgs_converged=optimum.converged, lbfgs_message=optimum.message, gradient_norm=optimum.gradient_norm,
            evaluation=play(known, time_varying_linear_policy(optimum.gains), n),
        )
    references["zero_control"] = dict(
        game="known", exact_cost=instance.expected_cost(np.zeros(instance.gain_shape)),
        evaluation=play(known, zero, n),
    )
    if proximity is None:
        return references
    proximity_game = game_model(proximity)
    oracle = best_masked_linear_gain(proximity_game, settings.oracle_episodes, ORACLE_SEED)
    oracle_policy = masked_linear_policy(proximity_game, torch.from_numpy(oracle.gain))
    references["proximity_oracle"] = dict(
        game="proximity", training_cost=oracle.training_cost, training_episodes=settings.oracle_episodes,
        lbfgs_evaluations=len(oracle.costs), gain=oracle.gain.tolist(),
        note="fitted on these training episodes (in-sample), scored on the evaluation episodes",
        evaluation=play(proximity, oracle_policy, n),
    )
    references["proximity_zero_control"] = dict(game="proximity", evaluation=play(proximity, zero, n))
    return references


def run_centralized(task: GainGainClass, settings: Settings) -> MethodRun:
    solution = solve_finite_horizon_lqr(game_model(task).instance)
    return MethodRun(
        iterations=[0],  # nothing to train: one point, drawn as a line
        costs=[solution.expected_cost],
        episodes_per_iteration=0,
        evaluation=play(task, time_varying_linear_policy(solution.gains), settings.evaluation_episodes),
        details=dict(exact_cost=solution.expected_cost, curve_cost="exact expectation"),
    )


def run_zeroth_order(task: GainGainClass, settings: Settings, seed: int, authors: bool = False) -> MethodRun:
    """Two-point estimator (two episodes per iteration), or with ``authors`` the paper code's
    biased one-point estimator at its settings (one episode per iteration)."""
    estimator = "authors_one_point" if authors else "two_point"
    episodes_per_iteration = 1 if authors else 2
    iterations = settings.episode_budget // episodes_per_iteration
    options = dict(
        smoothing_radius=settings.authors_zo_smoothing_radius if authors else settings.zo_smoothing_radius,
        step_size=settings.authors_zo_step_size if authors else settings.zo_step_size,
    )
    result = zeroth_order_distributed_lqr(
        game_model(task).instance, iterations=iterations, estimator=estimator, directions_per_step=1,
        rollouts_per_step=1, eval_every=settings.zo_eval_every, seed=seed, **options,
    )
    return MethodRun(
        iterations=result.history_iterations.tolist(),
        costs=result.history_costs.tolist(),
        episodes_per_iteration=episodes_per_iteration,
        evaluation=play(task, time_varying_linear_policy(result.gains), settings.evaluation_episodes),
        details=dict(
            exact_cost=result.final_cost, curve_cost="exact expectation", diverged_at=result.diverged_at,
            iterations=iterations, estimator=estimator, **options,
        ),
    )


def mappo_experiment(
    task: GainGainClass, settings: Settings, seed: int, save_folder: str, callbacks: Sequence[Callback] = ()
) -> Experiment:
    """BenchMARL's MAPPO on the LQR game with the settings of the module docstring."""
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
    config.save_folder = save_folder
    model = dataclasses.replace(  # checked by the config
        AttentionGainConfig.get_from_yaml(), gain_layer_width=settings.gain_layer_width, learn_scale=settings.learn_scale
    )
    algorithm = MappoConfig.get_from_yaml()
    algorithm.use_tanh_normal = False
    algorithm.scale_mapping = settings.scale_mapping
    algorithm.lmbda = settings.lmbda
    return Experiment(
        task=task,
        algorithm_config=algorithm,
        model_config=model,
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=seed,
        config=config,
        callbacks=list(callbacks),
    )


def run_attention_gain(task: GainGainClass, settings: Settings, seed: int) -> MethodRun:
    curve = GameCostCurve(settings.rl_eval_every, settings.rl_iterations, task.config["max_steps"])
    trace = TrainingTrace()
    decay_start = settings.lr_decay_start_episode // settings.episodes_per_batch
    callbacks = [curve, trace, *lr_decay_callbacks(settings.rl_iterations, settings.lr_final_fraction, decay_start)]
    if settings.gain_readout_lr_fraction != 1.0:
        callbacks.append(GainReadoutLr(settings.gain_readout_lr_fraction))
    with tempfile.TemporaryDirectory() as save_folder:  # BenchMARL's run folder holds nothing we keep
        mappo_experiment(task, settings, seed, save_folder, callbacks).run()
    return MethodRun(
        iterations=curve.iterations_done,
        costs=[float(e.costs.mean()) for e in curve.evaluations],
        episodes_per_iteration=settings.episodes_per_batch,
        evaluation=curve.evaluations[-1],
        details=dict(
            curve_cost="mean over the evaluation episodes", iterations=settings.rl_iterations,
            **trace.series,
        ),
    )


def run_model_based(task: GainGainClass, settings: Settings, seed: int, method: str) -> MethodRun:
    """The authors' training of ours: ``backprop`` minimises the mean episode cost by
    backpropagation through the known dynamics and cost, ``reinforce`` their REINFORCE loss
    (``lqr_model_based.authors_reinforce_loss``). The actor is the one BenchMARL builds for
    MAPPO, so that the same policy module plays the evaluation episodes."""
    horizon = task.config["max_steps"]
    game = game_model(task)
    curve = GameCostCurve(settings.rl_eval_every, settings.rl_iterations, horizon)
    with tempfile.TemporaryDirectory() as save_folder:
        experiment = mappo_experiment(task, settings, seed, save_folder, [curve])
        actor = next(m for m in experiment.policy.modules() if isinstance(m, AttentionGain))
        action_dim = task.config["agent_action_dim"]

        def policy(states: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
            observations = game.observations(states, step, task.config["observe_time"])
            return actor.feedback(observations)[..., :action_dim].double().flatten(-2)  # the loc

        optimizer = torch.optim.Adam(actor.parameters(), lr=settings.model_based_lr)
        for iteration in tqdm(range(settings.rl_iterations), desc=method, leave=False):
            episodes = sample_episodes(game, settings.episodes_per_batch, seed=seed * 1_000_003 + iteration)
            if method == "backprop":
                loss = episode_costs(game, policy, episodes).mean()
            else:
                loss = authors_reinforce_loss(game, policy, episodes, settings.authors_reinforce_scale)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            done = iteration + 1
            if done % settings.rl_eval_every == 0 or done == settings.rl_iterations:
                curve.record(done)
    return MethodRun(
        iterations=curve.iterations_done,
        costs=[float(e.costs.mean()) for e in curve.evaluations],
        episodes_per_iteration=settings.episodes_per_batch,
        evaluation=curve.evaluations[-1],
        details=dict(
            curve_cost="mean over the evaluation episodes", iterations=settings.rl_iterations,
            lr=settings.model_based_lr,
            **({"scale": settings.authors_reinforce_scale} if method == "reinforce" else {}),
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


def mean_and_error(costs: np.ndarray) -> Dict[str, float]:
    return {"mean": float(costs.mean()), "standard_error": float(costs.std(ddof=1) / np.sqrt(len(costs)))}


def table_rows(runs: Dict[str, MethodRun], references: Dict[str, dict], proximity_game: str) -> List[dict]:
    """One row per method and reference line, every cost from the same evaluation episodes."""
    centralized = runs["centralized_lqr"].evaluation.costs if "centralized_lqr" in runs else None
    rows = []
    for name, reference in references.items():
        game = reference["game"]
        rows.append(dict(
            name=name, label=CLASS_LABELS.get(name) or CLASS_LABELS[name.removeprefix("proximity_")], kind="reference",
            game=proximity_game if game == "proximity" else game, exact_cost=reference.get("exact_cost"),
            **_scored(reference["evaluation"], centralized if game == "known" else None, None),
        ))
    for name, run in runs.items():
        method = METHODS[name]
        reference = references[method.reference]["evaluation"].costs if method.reference else None
        rows.append(dict(
            name=name, label=method.label, kind="method",
            game=proximity_game if method.game == "proximity" else method.game,
            exact_cost=run.details.get("exact_cost"), reference=method.reference,
            training_episodes=run.iterations[-1] * run.episodes_per_iteration,
            **_scored(run.evaluation, centralized if method.game == "known" else None, reference),
        ))
    return rows


def _scored(evaluation: Evaluation, centralized: Optional[np.ndarray], reference: Optional[np.ndarray]) -> dict:
    costs = evaluation.costs
    mean = mean_and_error(costs)
    row = dict(
        evaluation_cost=mean["mean"], evaluation_standard_error=mean["standard_error"],
        edge_density=evaluation.edge_density,
    )
    if centralized is not None:
        gap = paired_gap(costs, centralized)
        row.update(gap_to_centralized=gap["gap"], gap_to_centralized_se=gap["standard_error"])
    if reference is not None:
        gap = paired_gap(costs, reference)
        row.update(gap_to_reference=gap["gap"], gap_to_reference_se=gap["standard_error"])
    return row


def plot(runs: Dict[str, MethodRun], references: Dict[str, dict], path: Path, settings: Settings, proximity_game: str):
    # One panel per game that a method played: a run of known-graph methods only has no proximity panel.
    games = [game for game in ("known", "proximity") if any(METHODS[name].game == game for name in runs)]
    figure = Figure(figsize=(6 * len(games), 4.8))
    axes = dict(zip(games, figure.subplots(1, len(games), squeeze=False)[0]))
    styles = dict(zip([*POLICY_CLASSES, "proximity_oracle"], [":", "-.", "--", (0, (1, 3)), (0, (3, 1, 1, 1, 1, 1)), (0, (5, 1, 1, 1)), "--"]))
    for name, reference in references.items():
        if name.endswith("zero_control") or reference["game"] not in axes:
            continue
        cost = reference["evaluation"].costs.mean()
        axes[reference["game"]].axhline(
            cost, color="grey", linestyle=styles[name], label=f"optimum: {CLASS_LABELS[name]} ({cost:.4f})"
        )
    for name, run in runs.items():
        method = METHODS[name]
        ax = axes[method.game]
        if name == "centralized_lqr":
            ax.axhline(run.costs[0], color="black", linestyle="--", label=f"{method.label} ({run.costs[0]:.4f})")
            continue
        episodes = [max(i * run.episodes_per_iteration, 1) for i in run.iterations]
        ax.plot(episodes, run.costs, marker=None if name == "zeroth_order" else ".", markersize=3, label=method.label)
    for game, ax in axes.items():
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("training episodes (the iterate before any update at 1)")
        ax.set_ylabel("game cost")
        ax.legend(fontsize=7)
    if "known" in axes:
        axes["known"].set_title(
            f"known graph W(k), x(0) in [-0.1, 0.1]; budget {settings.episode_budget} episodes each", fontsize=9
        )
    if "proximity" in axes:
        bound = GAMES[proximity_game]["initial_state_bound"]
        axes["proximity"].set_title(f"proximity graph (|x_i - x_j| < 0.2), x(0) in [-{bound}, {bound}]", fontsize=9)
    figure.suptitle(
        f"Distributed LQR, N = 5, K = 30. Ours and reference lines: mean of {settings.evaluation_episodes} "
        "common evaluation episodes; LQR and zeroth-order curves: exact expectation",
        fontsize=9,
    )
    figure.tight_layout()
    with atomic_path(path) as partial:
        figure.savefig(partial, dpi=150)


def default_out(quick: bool) -> Path:
    return RESULTS / ("quick" if quick else "")


def write_csv(path: Path, rows: List[dict]) -> None:
    columns = list(dict.fromkeys(key for row in rows for key in row))
    with atomic_path(path) as partial, open(partial, "w", newline="") as f:
        writer = csv.DictWriter(f, columns)
        writer.writeheader()
        writer.writerows(rows)


def gain_layer_width(text: str) -> Optional[int]:
    """``--gain-layer-width``: a positive int, or ``none`` (U X features, the yaml's default)."""
    if text.lower() == "none":
        return None
    try:
        return int_at_least(1)(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a positive int or none") from None


def exploration_scale(text: str) -> float:
    """``--hold-exploration-scale``: a finite number above the scale mapping's floor."""
    value = positive_float(text)
    if value <= EXPLORATION_SCALE_FLOOR:
        raise argparse.ArgumentTypeError(f"{value:g}: expected a scale above the floor {EXPLORATION_SCALE_FLOOR:g}")
    return value


def main(argv: Optional[Sequence[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny budgets (a smoke run), into results/lqr/quick")
    parser.add_argument("--seed", type=int, default=0, help="seed of training and of the zeroth-order method")
    parser.add_argument("--out", type=Path, help="default results/lqr, with --quick results/lqr/quick")
    parser.add_argument("--overwrite", action="store_true", help="replace the files of an earlier run in --out")
    parser.add_argument("--methods", nargs="+", choices=list(METHODS), default=list(MAIN_METHODS),
                        help="default: all but zeroth_order_authors")
    parser.add_argument("--proximity-game", choices=[g for g in GAMES if g != "known"], default="proximity")
    parser.add_argument("--episode-budget", type=int_at_least(1), help="training episodes per method, instead of the scale's")
    parser.add_argument("--lr", type=positive_float, help=f"ours: MAPPO's learning rate; default {SETTINGS['full'].lr:g}")
    parser.add_argument("--lr-final-fraction", type=float, help="ours: MAPPO's last learning rate over its first (linear decay; default 1, constant)")
    parser.add_argument("--lr-decay-from-episode", type=int_at_least(0),
                        help="ours: training episodes at the constant rate before that decay begins (default 0)")
    parser.add_argument("--reward-scale", type=positive_float,
                        help=f"ours: the known game's reward per unit of stage cost; default {SETTINGS['full'].reward_scale:g}")
    parser.add_argument("--hold-exploration-scale", type=exploration_scale,
                        help="ours: keep the exploration scale at this value instead of learning it from 0.005")
    parser.add_argument("--normalise-critic-state", action="store_true",
                        help="ours: the critic reads the states over the game's initial state bound")
    parser.add_argument("--gain-layer-width", type=gain_layer_width, default=argparse.SUPPRESS,
                        help="ours: features of the last attention layer, or none (U X = 1, the default)")
    parser.add_argument("--model-based-lr", type=positive_float, help=f"backprop and reinforce: Adam's learning rate; default {SETTINGS['full'].model_based_lr}")
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    settings = SETTINGS["quick" if args.quick else "full"]
    if args.episode_budget is not None:
        settings = dataclasses.replace(settings, episode_budget=args.episode_budget)
    check_decay_arguments(parser, args.lr_final_fraction, "--lr-decay-from-episode", args.lr_decay_from_episode,
                          settings.episode_budget, "the episode budget")
    # An option that none of the chosen methods reads is refused rather than ignored.
    given = {"--lr": args.lr is not None,
             "--lr-final-fraction": args.lr_final_fraction is not None,
             "--lr-decay-from-episode": args.lr_decay_from_episode is not None,
             "--reward-scale": args.reward_scale is not None,
             "--hold-exploration-scale": args.hold_exploration_scale is not None,
             "--normalise-critic-state": args.normalise_critic_state,
             "--gain-layer-width": "gain_layer_width" in vars(args),
             "--model-based-lr": args.model_based_lr is not None}
    refuse_unread_options(parser, given, METHODS_READING, args.methods, "methods")
    if args.lr is not None:
        settings = dataclasses.replace(settings, lr=args.lr)
    if args.lr_final_fraction is not None:
        settings = dataclasses.replace(settings, lr_final_fraction=args.lr_final_fraction)
    if args.lr_decay_from_episode is not None:
        settings = dataclasses.replace(settings, lr_decay_start_episode=args.lr_decay_from_episode)
    if args.reward_scale is not None:
        settings = dataclasses.replace(settings, reward_scale=args.reward_scale)
    if args.hold_exploration_scale is not None:
        settings = dataclasses.replace(
            settings, scale_mapping=held_scale_mapping(args.hold_exploration_scale), learn_scale=False
        )
    if args.normalise_critic_state:
        settings = dataclasses.replace(settings, normalise_critic_state=True)
    if "gain_layer_width" in vars(args):
        settings = dataclasses.replace(settings, gain_layer_width=args.gain_layer_width)
    if args.model_based_lr is not None:
        settings = dataclasses.replace(settings, model_based_lr=args.model_based_lr)
    out = args.out or default_out(args.quick)
    try:
        claim_output_dir(out, args.overwrite, OUTPUT_FILES)
    except OutputExistsError as error:
        parser.error(str(error))
    torch.set_num_threads(1)
    # Subnormal floats (Adam's second moments of tiny gradients, say) are many times slower on
    # CPU; treating them as zero changes nothing measurable here.
    torch.set_flush_denormal(True)
    started = time.perf_counter()

    games = {"known": "known", "proximity": args.proximity_game}
    known = lqr_task("known")
    plays_proximity = any(METHODS[name].game == "proximity" for name in args.methods)
    references = reference_runs(known, lqr_task(args.proximity_game) if plays_proximity else None, settings)
    runs: Dict[str, MethodRun] = {}
    progress = tqdm(args.methods, desc="methods")
    for name in progress:
        method = METHODS[name]
        progress.set_description(method.label)
        method_started = time.perf_counter()
        if name == "centralized_lqr":
            runs[name] = run_centralized(known, settings)
        elif name in ("zeroth_order", "zeroth_order_authors"):
            runs[name] = run_zeroth_order(known, settings, args.seed, authors=name == "zeroth_order_authors")
        elif name in ("backprop", "reinforce"):
            task = lqr_task(games[method.game], method.observe_time, settings.reward_scale)
            runs[name] = run_model_based(task, settings, args.seed, name)
        else:
            task = lqr_task(
                games[method.game], method.observe_time, settings.reward_scale, settings.reward_split,
                settings.normalise_critic_state,
            )
            runs[name] = run_attention_gain(task, settings, args.seed)
        runs[name].details["wall_time_s"] = time.perf_counter() - method_started

    rows = table_rows(runs, references, args.proximity_game)
    write_csv(out / "table.csv", rows)
    with atomic_path(out / "curves.csv") as partial, open(partial, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["method", "game", "iteration", "episodes", "cost", "seed"])
        for name, run in runs.items():
            for iteration, cost in zip(run.iterations, run.costs):
                game = games[METHODS[name].game]
                writer.writerow([name, game, iteration, iteration * run.episodes_per_iteration, cost, args.seed])
    plot(runs, references, out / "cost_vs_episodes.png", settings, args.proximity_game)
    summary = dict(
        command=" ".join(["python -m benchmarl_gaingain.experiments.lqr", *argv]),
        seed=args.seed,
        scale="quick" if args.quick else "full",
        settings=dict(dataclasses.asdict(settings), rl_iterations=settings.rl_iterations),
        games={name: lqr_task(game).config for name, game in games.items()},
        evaluation=dict(
            episodes=settings.evaluation_episodes, seed=EVALUATION_SEED,
            note="every evaluation_cost and gap is over these episodes, which every method of a game plays",
        ),
        table=rows,
        references={name: {k: v for k, v in r.items() if k != "evaluation"} for name, r in references.items()},
        methods={name: run.details for name, run in runs.items()},
        wall_time_s=time.perf_counter() - started,
        versions=package_versions(),
    )
    write_json(out / "summary.json", summary)
    print(json.dumps({row["name"]: row["evaluation_cost"] for row in rows}, indent=2))


if __name__ == "__main__":
    main()
