"""Model-based solutions of the LQR game: backpropagation through its known dynamics and cost.

Everything here differentiates episodes of ``tasks/lqr_game.GameModel``, the same dynamics,
graphs and cost that the VMAS scenario steps, played on fixed sampled episodes (initial states
and noise drawn once: common random numbers, so that two parameter values are compared on the
same episodes and the gradient is that of one fixed sample average).

- :func:`best_masked_linear_gain`: the reference of the proximity game. With the proximity
  graph the gain mask and the cost depend on the state, so there is no closed form; the best
  time-invariant gain ``u = -(G (.) W(x)) x`` is found by L-BFGS on many sampled episodes. An
  oracle that knows the model, which ours (model-free) should match.
- :func:`episode_costs`: costs of any policy ``u = policy(x, k)`` on given episodes; its mean
  is the loss of the authors' known-graph training of ours (``lqr.py --methods backprop``).
- :func:`authors_reinforce_loss`: the authors' "model-free" REINFORCE (``--methods reinforce``).
"""

from __future__ import annotations

import dataclasses
from typing import Callable, List

import numpy as np
import torch
from torch import Tensor

from benchmarl_gaingain.tasks.lqr_game import GameModel, block_mask

Policy = Callable[[Tensor, Tensor], Tensor]  # (states [b, N X], steps [b]) -> actions [b, N U]


@dataclasses.dataclass(frozen=True)
class Episodes:
    """Initial states [n, N X] and noise [K, n, N X], float64."""

    initial_states: Tensor
    noise: Tensor

    @property
    def count(self) -> int:
        return self.initial_states.shape[0]


def sample_episodes(game: GameModel, n_episodes: int, seed: int) -> Episodes:
    """The game's episode randomness (``LqrInstance.sample_episode_randomness``) as tensors."""
    initial_states, noise = game.instance.sample_episode_randomness((n_episodes,), np.random.default_rng(seed))
    return Episodes(torch.from_numpy(initial_states), torch.from_numpy(noise))


def episode_costs(game: GameModel, policy: Policy, episodes: Episodes) -> Tensor:
    """Each episode's cost under ``policy``, [n], differentiable."""
    states = episodes.initial_states
    cost = states.new_zeros(episodes.count)
    for k in range(game.instance.horizon):
        step = torch.full((episodes.count,), k, dtype=torch.long)
        actions = policy(states, step)
        cost = cost + game.stage_cost(states, actions, step)
        states = game.next_state(states, actions, episodes.noise[k])
    return cost + game.terminal_cost(states)


def time_varying_linear_policy(gains: np.ndarray) -> Policy:
    """u(k) = -gains[k] x(k), gains [K, N U, N X] (already masked where the class says so)."""
    gains = torch.as_tensor(np.asarray(gains), dtype=torch.float64)
    return lambda states, step: -torch.einsum("bux,bx->bu", gains[step], states)


def masked_linear_policy(game: GameModel, gain: Tensor) -> Policy:
    """u(k) = -(G (.) kron(W(k), ones)) x(k), with W(k) the game's communication graph."""
    instance = game.instance

    def policy(states: Tensor, step: Tensor) -> Tensor:
        graph = game.communication_graph(states, step)
        mask = block_mask(graph, instance.agent_action_dim, instance.agent_state_dim)
        return -torch.einsum("bux,bx->bu", gain * mask, states)

    return policy


@dataclasses.dataclass(frozen=True)
class MaskedGainResult:
    gain: np.ndarray  # [N U, N X]
    training_cost: float  # mean over the training episodes
    costs: List[float]  # at each L-BFGS function evaluation


def best_masked_linear_gain(
    game: GameModel, n_episodes: int = 4000, seed: int = 1, max_iterations: int = 200
) -> MaskedGainResult:
    """The time-invariant linear gain masked by the game's graph that minimises the mean cost of
    ``n_episodes`` fixed episodes (L-BFGS from the zero gain). The mask is piecewise constant in
    the state, so the sample average is piecewise smooth and its gradient exact almost everywhere."""
    episodes = sample_episodes(game, n_episodes, seed)
    instance = game.instance
    gain = torch.zeros(instance.action_dim, instance.state_dim, dtype=torch.float64, requires_grad=True)
    optimizer = torch.optim.LBFGS(
        [gain], lr=1.0, max_iter=max_iterations, tolerance_grad=1e-12, tolerance_change=1e-14,
        history_size=30, line_search_fn="strong_wolfe",
    )
    costs: List[float] = []

    def closure() -> Tensor:
        optimizer.zero_grad()
        cost = episode_costs(game, masked_linear_policy(game, gain), episodes).mean()
        cost.backward()
        costs.append(cost.item())
        return cost

    optimizer.step(closure)
    final = gain.detach()
    with torch.no_grad():
        training_cost = float(episode_costs(game, masked_linear_policy(game, final), episodes).mean())
    return MaskedGainResult(gain=final.numpy(), training_cost=training_cost, costs=costs)


def authors_reinforce_loss(game: GameModel, policy: Policy, episodes: Episodes, scale: float) -> Tensor:
    """The loss of the authors' unknown-graph training (``case_1_linear_system.py``, gamma = 1):
    actions ``u = policy(x, k) + scale * eps`` by ``rsample``, and ``sum_k -log pi(u(k)) G(k)``
    with the returns-to-go ``G(k)`` (minus the cost from step k on) *not detached*.

    Two consequences, which the experiment shows side by side with MAPPO. With ``rsample`` and a
    fixed scale, ``log pi(u)`` depends only on ``eps``, so the score-function term is zero and
    no gradient comes from it. What is left is ``sum_k log pi(u(k)) dG(k)/dtheta``: the gradient
    of the costs-to-go through the known dynamics and cost (a model-based gradient), weighted by
    ``log pi`` (7.8 in expectation per action at scale 1e-4; averaged over the agents' actions,
    as their code does). Their code leaves the terminal cost out of
    the returns; here it is in the last step's, as in the game. Mean over the episodes."""
    states = episodes.initial_states
    log_probs, costs = [], []
    for k in range(game.instance.horizon):
        step = torch.full((episodes.count,), k, dtype=torch.long)
        distribution = torch.distributions.Normal(policy(states, step), scale)
        actions = distribution.rsample()
        log_probs.append(distribution.log_prob(actions).mean(-1))
        costs.append(game.stage_cost(states, actions, step))
        states = game.next_state(states, actions, episodes.noise[k])
    costs[-1] = costs[-1] + game.terminal_cost(states)
    costs_to_go = torch.stack(costs).flip(0).cumsum(0).flip(0)  # [K, n]
    return (torch.stack(log_probs) * costs_to_go).sum(0).mean()  # -log pi * G with G = -cost to go
