"""Can MAPPO's critic fit the LQR game's values? BenchMARL's MLP critic, fitted to returns alone.

    OMP_NUM_THREADS=1 python -m benchmarl_gaingain.experiments.lqr_critic_fit [--quick]
        [--iterations I] [--seeds S ...] [--reward-scale R] [--out DIR] [--overwrite]

MAPPO's advantages are returns minus the critic's values. What makes them informative is the
part of the return that differs between states at the same step k: a critic that only learns
each step's mean return leaves all of it in the advantage, as noise. This fits BenchMARL's
critic (its MLP yaml, on the task's global state [x / critic_state_scale, k / K]) with MAPPO's
optimiser settings of ``lqr.py`` (Adam at its lr and epsilon, gradient norm clipped as
BenchMARL does, epochs x minibatches on a fresh batch of episodes each iteration) to the
undiscounted Monte Carlo returns (MAPPO's targets are GAE with lambda = 0.95, which lean on the
critic itself; the Monte Carlo return is the target they approach) of fixed policies:

- ``initial``: ours before any update (its gains start at zero, so zero mean action), exploring at
  its initial scale 0.005;
- ``optimum``: the best time-invariant masked linear gain (the known game's reference), with the
  same exploration noise: the values MAPPO's critic must fit near the end.

Each is scored on held-out episodes by the explained variance of the returns, overall and
*within step* (both centred on each step's mean first). The reference is the least-squares fit
of each step's returns by a quadratic form in x plus a constant, the exact shape of a linear
policy's value in this game, on the same training episodes: a critic can get near it, not above
it (returns carry the future noise, which no value explains).

Writes ``critic_fit.csv``, ``.json`` (the command, seeds, budget, settings and package versions)
and ``.png`` to ``--out`` (default ``results/lqr/critic_fit``, ``results/lqr/critic_fit/quick``
with ``--quick``). About a minute; no environment, the game's model (``GameModel``) plays.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch
from benchmarl.experiment import ExperimentConfig
from benchmarl.models import MlpConfig
from matplotlib.figure import Figure
from tensordict import TensorDict
from torch import Tensor
from torchrl.modules import MLP
from tqdm import tqdm

from benchmarl_gaingain.baselines.constrained_lqr import class_optimum
from benchmarl_gaingain.experiments import lqr
from benchmarl_gaingain.experiments.lqr_model_based import sample_episodes, time_varying_linear_policy
from benchmarl_gaingain.output_files import (
    atomic_path, claim_output_dir, int_at_least, OutputExistsError, positive_float, write_json
)
from benchmarl_gaingain.tasks.lqr_game import GameModel
from benchmarl_gaingain.tasks.registry import STATE, STEP_COUNT, TeamState
from benchmarl_gaingain.versions import package_versions

OUTPUT_FILES = ["critic_fit.csv", "critic_fit.json", "critic_fit.png"]
# Ours' exploration scale before any update: the value of lqr.Settings.scale_mapping at 0.
INITIAL_EXPLORATION_SCALE = 0.005
HELD_OUT_EPISODES = 500
HELD_OUT_SEED = 999_983
# (game, policy, critic state scale as "raw" or "normalised"). On the proximity game the
# initial state bound is 1, so its normalised state is the raw one.
CASES = [
    ("known", "initial", "raw"), ("known", "initial", "normalised"),
    ("known", "optimum", "raw"), ("known", "optimum", "normalised"),
    ("proximity", "initial", "raw"),
]
SCORED_AT = (1, 3, 5, 10, 20, 50, 100, 200, 400)
SATURATION = 3.0  # |z| beyond which tanh'(z) < 0.01
OWN_STATE = "own_state"


def returns_of(
    game: GameModel, policy: Callable, reward_scale: float, n_episodes: int, seed: int,
    exploration_scale: float = INITIAL_EXPLORATION_SCALE,
) -> Tuple[Tensor, Tensor]:
    """States [K, n, N X] and each agent's return-to-go [K, n] (the team reward
    -reward_scale c(k) / N summed from k on, gamma = 1) of ``policy`` plus Gaussian exploration
    noise of ``exploration_scale``."""
    instance = game.instance
    episodes = sample_episodes(game, n_episodes, seed)
    generator = torch.Generator().manual_seed(seed)
    states, stage_costs, all_states = episodes.initial_states, [], []
    for k in range(instance.horizon):
        step = torch.full((n_episodes,), k, dtype=torch.long)
        noise = exploration_scale * torch.randn(n_episodes, instance.action_dim, generator=generator, dtype=torch.float64)
        actions = policy(states, step) + noise
        all_states.append(states)
        cost = game.stage_cost(states, actions, step)
        states = game.next_state(states, actions, episodes.noise[k])
        stage_costs.append(cost + game.terminal_cost(states) if k == instance.horizon - 1 else cost)
    costs_to_go = torch.stack(stage_costs).flip(0).cumsum(0).flip(0)
    return torch.stack(all_states), -reward_scale / instance.n_agents * costs_to_go


def critic_inputs(states: Tensor, state_scale: float) -> Tensor:
    """The task's global state [x / state_scale, k / K] of ``states`` [K, n, N X], written by the
    task's own transform (tasks/registry.TeamState), float32."""
    horizon, n_episodes = states.shape[:2]
    steps = torch.arange(horizon)[:, None, None].expand(-1, n_episodes, 1)
    # TeamState flattens each agent's own_state [N, X]; [N X, 1] flattens to the same order.
    # torchrl transforms compute in _call (forward is for replay buffers and modules).
    written = TeamState(OWN_STATE, horizon, state_scale)._call(TensorDict(
        {OWN_STATE: states.unsqueeze(-1), STEP_COUNT: steps}, batch_size=[horizon, n_episodes]
    ))
    return written[STATE].float()


def explained_variances(returns: Tensor, values: Tensor) -> Dict[str, float]:
    """1 - Var(returns - values) / Var(returns), overall and within step ([K, n] each)."""
    errors = returns - values
    centred = lambda v: v - v.mean(dim=1, keepdim=True)  # noqa: E731
    return {
        "explained_variance": float(1 - errors.var() / returns.var()),
        "explained_within_step": float(1 - centred(errors).var() / centred(returns).var()),
    }


def saturated_fractions(critic: MLP, inputs: Tensor) -> Tuple[Tensor, Dict[str, float]]:
    """The critic's values on ``inputs`` and, per hidden layer, the fraction of its pre-activations
    beyond +-SATURATION (where tanh's slope is below 1%: a unit there passes almost no gradient,
    and a layer of them outputs a constant)."""
    linears = [module for module in critic.modules() if isinstance(module, torch.nn.Linear)][:-1]
    fractions: Dict[str, float] = {}
    hooks = [
        linear.register_forward_hook(
            lambda module, args, output, name=f"saturated_layer_{i}": fractions.__setitem__(
                name, float((output.abs() > SATURATION).float().mean())
            )
        )
        for i, linear in enumerate(linears, start=1)
    ]
    try:
        values = critic(inputs)
    finally:
        for hook in hooks:
            hook.remove()
    return values, fractions


def quadratic_fit_reference(train_states: Tensor, train_returns: Tensor, states: Tensor, returns: Tensor) -> Dict[str, float]:
    """Explained variances of the per-step least-squares fit of the returns by x^T P_k x + c_k."""
    upper = torch.triu_indices(states.shape[-1], states.shape[-1])

    def features(x: Tensor) -> np.ndarray:
        products = (x[..., :, None] * x[..., None, :])[..., upper[0], upper[1]]
        return torch.cat([products, torch.ones_like(x[..., :1])], dim=-1).numpy()

    train_features, test_features = features(train_states), features(states)
    values = np.stack([
        test_features[k] @ np.linalg.lstsq(train_features[k], train_returns[k].numpy(), rcond=None)[0]
        for k in range(states.shape[0])
    ])
    return explained_variances(returns, torch.from_numpy(values))


def fit_critic(
    game: GameModel, policy: Callable, reward_scale: float, state_scale: float, settings: lqr.Settings,
    iterations: int, seed: int, held_out: Tuple[Tensor, Tensor],
) -> Tuple[List[dict], Tuple[Tensor, Tensor]]:
    """Fits a fresh critic for ``iterations`` MAPPO updates; returns its scores at SCORED_AT and
    every training batch (for the reference fit)."""
    torch.manual_seed(seed)
    mlp = MlpConfig.get_from_yaml()
    experiment = ExperimentConfig.get_from_yaml()
    n_inputs = game.instance.state_dim + 1
    critic = MLP(in_features=n_inputs, out_features=1, num_cells=mlp.num_cells, activation_class=mlp.activation_class)
    optimizer = torch.optim.Adam(critic.parameters(), lr=settings.lr, eps=experiment.adam_eps)
    held_out_inputs = critic_inputs(held_out[0], state_scale)
    scores, batches = [], []
    for iteration in range(1, iterations + 1):
        states, returns = returns_of(game, policy, reward_scale, settings.episodes_per_batch, seed * 1_000_003 + iteration)
        batches.append((states, returns))
        inputs, targets = critic_inputs(states, state_scale).flatten(0, 1), returns.flatten().float()
        for _ in range(settings.epochs):
            for minibatch in torch.randperm(len(targets)).chunk(settings.minibatches):
                loss = (critic(inputs[minibatch]).squeeze(-1) - targets[minibatch]).pow(2).mean()
                optimizer.zero_grad()
                loss.backward()
                if experiment.clip_grad_norm:
                    torch.nn.utils.clip_grad_norm_(critic.parameters(), experiment.clip_grad_val)
                optimizer.step()
        if iteration in SCORED_AT or iteration == iterations:
            with torch.no_grad():
                values, saturated = saturated_fractions(critic, held_out_inputs)
            scores.append(dict(iteration=iteration, episodes=iteration * settings.episodes_per_batch,
                               **explained_variances(held_out[1], values.squeeze(-1).double()), **saturated))
    states, returns = zip(*batches)
    return scores, (torch.cat(states, dim=1), torch.cat(returns, dim=1))


def plot(rows: List[dict], references: List[dict], path: Path, iterations: int, seeds: Sequence[int], reward_scale: float) -> None:
    figure = Figure(figsize=(12, 4.8))
    fit_axes, saturation_axes = figure.subplots(1, 2)
    colours = {case: f"C{i}" for i, case in enumerate(CASES)}
    last_layer = max(int(key.rsplit("_", 1)[1]) for key in rows[0] if key.startswith("saturated_layer_"))
    for case in CASES:
        game, policy, scale = case
        for seed in seeds:
            points = [r for r in rows if (r["game"], r["policy"], r["critic_state"], r["seed"]) == (*case, seed)]
            label = f"{game}, {policy} policy, {scale} state" if seed == seeds[0] else None
            episodes = [r["episodes"] for r in points]
            fit_axes.plot(episodes, [r["explained_within_step"] for r in points], marker=".", color=colours[case], label=label)
            saturation_axes.plot(episodes, [r[f"saturated_layer_{last_layer}"] for r in points], marker=".",
                                 color=colours[case], label=label)
        reference = next(r for r in references if (r["game"], r["policy"]) == case[:2] and r["seed"] == seeds[0])
        fit_axes.axhline(reference["explained_within_step"], color=colours[case], linestyle=":", linewidth=1)
    for ax in (fit_axes, saturation_axes):
        ax.set_xscale("log")
        ax.set_xlabel("training episodes of the critic (25 per iteration)")
        ax.legend(fontsize=7)
    fit_axes.set_ylim(-0.3, 1.0)
    fit_axes.set_ylabel("explained variance within step (held-out returns)")
    fit_axes.set_title("dotted: least-squares quadratic value per step (the reference)", fontsize=9)
    saturation_axes.set_ylim(0.0, 1.0)
    saturation_axes.set_ylabel(f"fraction of hidden layer {last_layer}'s pre-activations beyond +-{SATURATION:g}")
    figure.suptitle(
        f"BenchMARL's MLP critic fitted to the LQR game's returns (reward {reward_scale:g} per unit of cost), "
        f"seeds {list(seeds)}, {iterations} iterations", fontsize=9,
    )
    figure.tight_layout()
    with atomic_path(path) as partial:
        figure.savefig(partial, dpi=150, format="png")


def main(argv: Optional[Sequence[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="20 iterations, one seed, into results/lqr/critic_fit/quick")
    parser.add_argument("--iterations", type=int_at_least(1), help="MAPPO updates of each critic; default 400")
    parser.add_argument("--seeds", type=int, nargs="+", help="critic seeds (initialisation and batches); default 0 1 2")
    parser.add_argument("--reward-scale", type=positive_float,
                        help=f"the known game's reward per unit of stage cost (lqr.py's); default {lqr.SETTINGS['full'].reward_scale:g}")
    parser.add_argument("--out", type=Path)
    parser.add_argument("--overwrite", action="store_true", help="replace the files of an earlier run in --out")
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    iterations = args.iterations or (20 if args.quick else 400)
    seeds = args.seeds or ([0] if args.quick else [0, 1, 2])
    out = args.out or Path("results/lqr/critic_fit") / ("quick" if args.quick else "")
    try:
        claim_output_dir(out, args.overwrite, OUTPUT_FILES)
    except OutputExistsError as error:
        parser.error(str(error))
    torch.set_num_threads(1)
    settings = lqr.SETTINGS["full"]
    if args.reward_scale is not None:
        settings = dataclasses.replace(settings, reward_scale=args.reward_scale)
    tasks = {game: lqr.lqr_task(game, reward_scale=settings.reward_scale) for game in ("known", "proximity")}
    games = {game: lqr.game_model(task) for game, task in tasks.items()}
    optimum = class_optimum(games["known"].instance, "time_invariant_masked")
    policies = {
        "initial": lambda states, step: torch.zeros_like(states),
        "optimum": time_varying_linear_policy(optimum.gains),
    }
    # The held-out returns depend on the game and the policy only, not on the critic's state.
    held_outs = {
        (game, policy): returns_of(games[game], policies[policy], tasks[game].config["reward_scale"],
                                   HELD_OUT_EPISODES, HELD_OUT_SEED)
        for game, policy, _ in CASES
    }
    rows, references = [], []
    progress = tqdm(total=len(CASES) * len(seeds), desc="critics")
    for game_name, policy_name, state in CASES:
        game, config = games[game_name], tasks[game_name].config
        state_scale = config["initial_state_bound"] if state == "normalised" else 1.0
        held_out = held_outs[game_name, policy_name]
        for seed in seeds:
            scores, training = fit_critic(game, policies[policy_name], config["reward_scale"], state_scale, settings,
                                          iterations, seed, held_out)
            case = dict(game=game_name, policy=policy_name, critic_state=state, critic_state_scale=state_scale, seed=seed)
            rows.extend(dict(case, **score) for score in scores)
            if state == "raw":  # the reference does not depend on the critic's input scale
                references.append(dict(game=game_name, policy=policy_name, seed=seed, training_episodes=training[0].shape[1],
                                       **quadratic_fit_reference(*training, *held_out)))
            progress.update()
    progress.close()
    critic_config = MlpConfig.get_from_yaml()
    lqr.write_csv(out / "critic_fit.csv", rows + [dict(r, critic_state="quadratic least squares (reference)") for r in references])
    write_json(out / "critic_fit.json", dict(
        command=" ".join(["python -m benchmarl_gaingain.experiments.lqr_critic_fit", *argv]),
        scale="quick" if args.quick else "full", seeds=seeds, iterations=iterations,
        episodes_per_iteration=settings.episodes_per_batch, held_out_episodes=HELD_OUT_EPISODES,
        exploration_scale=INITIAL_EXPLORATION_SCALE, reward_scale=settings.reward_scale, lr=settings.lr, epochs=settings.epochs,
        minibatches=settings.minibatches, critic=dict(num_cells=list(critic_config.num_cells),
                                                      activation=critic_config.activation_class.__name__),
        games={game: task.config for game, task in tasks.items()},
        rows=rows, references=references, versions=package_versions(),
    ))
    plot(rows, references, out / "critic_fit.png", iterations, seeds, settings.reward_scale)
    for row in rows:
        if row["iteration"] == iterations:
            print(f"{row['game']}, {row['policy']}, {row['critic_state']} state, seed {row['seed']}: "
                  f"explained {row['explained_variance']:.3f}, within step {row['explained_within_step']:.3f}")
    for reference in references:
        print(f"reference {reference['game']}, {reference['policy']}, seed {reference['seed']}: "
              f"within step {reference['explained_within_step']:.3f}")


if __name__ == "__main__":
    main()
