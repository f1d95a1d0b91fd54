"""The distributed linear quadratic regulation game of the paper's Section ``subsec:lqr_results``
as a VMAS scenario.

N teams of one agent; agent i has state x_i and action u_i (scalars by default) and

    x(k + 1) = x(k) + B u(k) + w(k),   w ~ U[-1e-3, 1e-3],   x(0) ~ U[-a, a] (a = 0.1 in the paper),

for k = 0, ..., K - 1 (B block diagonal with the agents' b_i). One *instance* (b, M(k), R(k),
W(k)) comes from ``LqrInstance.random(seed=instance_seed)`` through :func:`game_instance`, which
the experiment calls too, so every method plays the same game; x(0) and w vary per episode.

VMAS needs physical agents, so the agents here are immovable, non-colliding bodies that only
carry actions: the game state lives in float64 tensors of this scenario and advances once per
env step in ``pre_step``; the bodies' positions mean nothing.

Communication graph G(k) (who agent i observes at step k), ``graph``:

- ``known``: the instance's random sparse W(k);
- ``proximity``: (i, j) linked iff |x_i(k) - x_j(k)| < ``proximity_radius`` (0.2 in the paper).

Cost and reward. As in the paper, the cost is masked by the adjacency of the graph the agents
communicate over: c(k) = x(k)^T (M(k) (.) W(k)) x(k) + u(k)^T (R(k) (.) W(k)) u(k), plus
x(K)^T (M(K) (.) W(K)) x(K) on the last step, where W(k) is the known graph's or the proximity
graph of x(k). Masking can make a matrix indefinite, which would let agents lower the cost with
large actions, so where the smallest eigenvalue falls below the instance's lowest eigenvalue
(0.2) the diagonal is shifted back up to it, as ``LqrInstance.random`` does for the known graph.
With the proximity graph the cost depends on the state through W, so it is no longer the
instance's quadratic game and the LQR optimum does not bound it; its reference is the best
linear gain masked by the same graph (``experiments/lqr_model_based.py``).

Rewards, ``reward_split``:

- ``team`` (default): every agent gets -reward_scale * c(k) / N: the rewards sum to
  -reward_scale * c(k) and each agent's return is the team's, so the game stays the cooperative
  one the baselines minimise. (An x_i (M x)_i split would also sum to -c(k), but then agent i
  would count the cross terms M_ij x_i x_j once instead of twice, and the agents' equilibrium
  would not be the team optimum.)
- ``own_terms``: agent i gets -reward_scale * c_i(k), the terms of c(k) in which x_i or u_i
  appears (cross terms in full, so the rewards sum to more than c(k)). The dynamics do not
  couple the agents, so u_i moves x_i only, and every term left out of c_i is moved by u_i only
  through the other agents' feedback on x_i: c_i drops the other agents' exploration noise from
  agent i's return at the price of that part of its gradient. A learning signal, not another
  game: the evaluation is on c(k).

``reward_scale`` only rescales the learning signal (costs are of order 1e-3 per step);
``info["stage_cost"]`` is the unscaled c(k) per env.

Observation of agent i (a dict, so BenchMARL's ``attention_gain`` picks its structured layout):
``own_state`` [X], ``neighbour_states`` [N - 1, X] (the other agents in index order, zero where
not neighbours) and ``neighbour_mask`` [N - 1] (1.0 for neighbours); with ``observe_time`` also
``own_features`` [1] = k / K, which the gains may depend on but which no gain multiplies.

Actions: continuous, clamped by VMAS to [-u_range, u_range]. The default u_range = 10 is far
above the actions this game needs (|u| well below 1 for |x| <= 0.1 and b_i <= 1), so the clamp
only guards against diverging policies and never shapes a reasonable one.
"""

from __future__ import annotations

from typing import Dict

import torch
from torch import Tensor
from vmas.simulator.core import Agent, Sphere, World
from vmas.simulator.dynamics.static import Static
from vmas.simulator.scenario import BaseScenario

from benchmarl_gaingain.baselines.lqr_instance import LqrInstance

GRAPHS = ("known", "proximity")
REWARD_SPLITS = ("team", "own_terms")
EIGENVALUE_FLOOR = 0.2  # the lowest eigenvalue of LqrInstance.random's cost matrices


def game_instance(
    horizon: int,
    n_agents: int = 5,
    instance_seed: int = 0,
    agent_state_dim: int = 1,
    agent_action_dim: int = 1,
    initial_state_bound: float = 0.1,
    sparse_cost: bool = True,
) -> LqrInstance:
    """The instance that the scenario with these options plays. ``sparse_cost=False`` gives the
    same b, W(k) and unmasked M(k), R(k) (the masks are applied after all draws)."""
    return LqrInstance.random(
        n_agents=n_agents,
        horizon=horizon,
        seed=instance_seed,
        agent_state_dim=agent_state_dim,
        agent_action_dim=agent_action_dim,
        initial_state_bound=initial_state_bound,
        eigenvalue_range=(EIGENVALUE_FLOOR, 1.0),
        sparse_cost=sparse_cost,
    )


def require_positive(name: str, value) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
        raise ValueError(f"lqr_game {name}={value!r}: expected a number > 0")


def proximity_graph(states: Tensor, radius: float) -> Tensor:
    """(i, j) linked iff |x_i - x_j| < radius: states [*batch, N, X] -> [*batch, N, N] bool."""
    return torch.cdist(states, states) < radius


def block_mask(graph: Tensor, row_block: int, column_block: int) -> Tensor:
    """kron(W, ones(row_block, column_block)) per batch entry: graph [*batch, N, N] ->
    [*batch, N row_block, N column_block], the entries that agent pairs linked by W may couple."""
    return graph.repeat_interleave(row_block, dim=-2).repeat_interleave(column_block, dim=-1)


def graph_masked(matrices: Tensor, graph: Tensor, block: int) -> Tensor:
    """M (.) kron(W, ones(block, block)) per batch entry, the diagonal shifted up where the
    smallest eigenvalue fell below ``EIGENVALUE_FLOOR`` (see the module docstring).
    matrices [*batch, N block, N block], graph [*batch, N, N] bool."""
    masked = matrices * block_mask(graph, block, block)
    shift = (EIGENVALUE_FLOOR - torch.linalg.eigvalsh(masked)[..., 0]).clamp(min=0)
    return masked + shift[..., None, None] * torch.eye(masked.shape[-1], dtype=masked.dtype, device=masked.device)


class GameModel:
    """The game's dynamics, communication graph and cost in float64 torch, differentiable in the
    states and actions: what the scenario steps, and what the model-based references
    (``experiments/lqr_model_based.py``) backpropagate through. States [batch, N X], actions
    [batch, N U], steps k [batch] (long)."""

    def __init__(
        self, graph: str, proximity_radius: float, device: torch.device | str = "cpu", horizon: int = 30,
        **instance_options,
    ):
        """``instance_options`` are :func:`game_instance`'s other arguments."""
        if graph not in GRAPHS:
            raise ValueError(f"lqr_game graph={graph!r}: expected one of {GRAPHS}")
        require_positive("proximity_radius", proximity_radius)
        self.instance = instance = game_instance(horizon, **instance_options)
        self.graph, self.proximity_radius = graph, proximity_radius

        def game_tensor(array) -> Tensor:
            return torch.tensor(array, dtype=torch.float64, device=device)

        # With the proximity graph the cost is masked anew at every step, so keep the raw matrices
        # (the same draws: LqrInstance.random masks after drawing everything).
        cost_instance = instance if graph == "known" else game_instance(horizon, **instance_options, sparse_cost=False)
        self.input_matrix = game_tensor(instance.input_matrix)  # [N X, N U]
        self.state_cost = game_tensor(cost_instance.state_cost)  # [K + 1, N X, N X]
        self.input_cost = game_tensor(cost_instance.input_cost)  # [K, N U, N U]
        self.adjacency = game_tensor(instance.adjacency).bool()  # [K + 1, N, N]
        # others[i] lists the agents other than i, in index order: the neighbour slots of agent i.
        n_agents = instance.n_agents
        everyone = torch.arange(n_agents, device=device)
        self.others = everyone.expand(n_agents, -1)[everyone[:, None] != everyone].view(n_agents, -1)

    def observations(self, states: Tensor, step: Tensor, observe_time: bool) -> Dict[str, Tensor]:
        """Every agent's observation (see the module docstring), float32, [batch, N, ...]."""
        n_agents = self.instance.n_agents
        agent_states = states.view(-1, n_agents, self.instance.agent_state_dim)  # [batch, N, X]
        everyone = torch.arange(n_agents, device=states.device)[:, None]
        linked = self.communication_graph(states, step)[:, everyone, self.others]
        neighbour_states = torch.where(linked.unsqueeze(-1), agent_states[:, self.others], 0.0)
        observations = {
            "own_state": agent_states.float(),  # [batch, N, X]
            "neighbour_states": neighbour_states.float(),  # [batch, N, N - 1, X]
            "neighbour_mask": linked.float(),  # [batch, N, N - 1]
        }
        if observe_time:
            time_fraction = (step / self.instance.horizon).float()
            observations["own_features"] = time_fraction[:, None, None].expand(-1, n_agents, 1)
        return observations

    def communication_graph(self, states: Tensor, step: Tensor) -> Tensor:
        """Adjacency at step k, [batch, N, N] bool."""
        if self.graph == "known":
            return self.adjacency[step]
        return proximity_graph(states.view(states.shape[0], self.instance.n_agents, -1), self.proximity_radius)

    def _cost_matrix(self, matrices: Tensor, block: int, states: Tensor, step: Tensor) -> Tensor:
        if self.graph == "known":
            return matrices[step]  # masked once by the instance
        return graph_masked(matrices[step], self.communication_graph(states, step), block)

    def stage_cost(self, states: Tensor, actions: Tensor, step: Tensor) -> Tensor:
        """x^T (M(k) (.) W(k)) x + u^T (R(k) (.) W(k)) u, [batch]."""
        state_weight = self._cost_matrix(self.state_cost, self.instance.agent_state_dim, states, step)
        input_weight = self._cost_matrix(self.input_cost, self.instance.agent_action_dim, states, step)
        return _quadratic(states, state_weight) + _quadratic(actions, input_weight)

    def agent_stage_costs(self, states: Tensor, actions: Tensor, step: Tensor) -> Tensor:
        """The terms of ``stage_cost`` in which agent i's state or action appears, [batch, N]."""
        state_weight = self._cost_matrix(self.state_cost, self.instance.agent_state_dim, states, step)
        input_weight = self._cost_matrix(self.input_cost, self.instance.agent_action_dim, states, step)
        return _terms_involving(states, state_weight, self.instance.n_agents) + _terms_involving(
            actions, input_weight, self.instance.n_agents
        )

    def terminal_cost(self, states: Tensor) -> Tensor:
        """x(K)^T (M(K) (.) W(K)) x(K), [batch]."""
        return _quadratic(states, self._terminal_weight(states))

    def agent_terminal_costs(self, states: Tensor) -> Tensor:
        """The terms of ``terminal_cost`` in which agent i's state appears, [batch, N]."""
        return _terms_involving(states, self._terminal_weight(states), self.instance.n_agents)

    def _terminal_weight(self, states: Tensor) -> Tensor:
        last = torch.full(states.shape[:1], self.instance.horizon, dtype=torch.long, device=states.device)
        return self._cost_matrix(self.state_cost, self.instance.agent_state_dim, states, last)

    def next_state(self, states: Tensor, actions: Tensor, noise: Tensor) -> Tensor:
        return states + actions @ self.input_matrix.T + noise


class LqrGameScenario(BaseScenario):
    def make_world(
        self,
        batch_dim: int,
        device: torch.device,
        horizon: int = 30,
        n_agents: int = 5,
        instance_seed: int = 0,
        agent_state_dim: int = 1,
        agent_action_dim: int = 1,
        graph: str = "known",
        proximity_radius: float = 0.2,
        initial_state_bound: float = 0.1,
        observe_time: bool = False,
        reward_scale: float = 1.0,
        reward_split: str = "team",
        u_range: float = 10.0,
    ) -> World:
        for name, value in (
            ("initial_state_bound", initial_state_bound), ("reward_scale", reward_scale), ("u_range", u_range),
        ):
            require_positive(name, value)
        if not isinstance(observe_time, bool):
            raise ValueError(f"lqr_game observe_time={observe_time!r}: expected true or false")
        if reward_split not in REWARD_SPLITS:
            raise ValueError(f"lqr_game reward_split={reward_split!r}: expected one of {list(REWARD_SPLITS)}")
        self.reward_split = reward_split
        self.game = GameModel(
            graph, proximity_radius, device, horizon, n_agents=n_agents, instance_seed=instance_seed,
            agent_state_dim=agent_state_dim, agent_action_dim=agent_action_dim,
            initial_state_bound=initial_state_bound,
        )
        self.instance = self.game.instance
        self.observe_time = observe_time
        self.reward_scale = reward_scale

        world = World(batch_dim, device, substeps=1)
        for i in range(n_agents):
            world.add_agent(
                Agent(
                    name=f"agent_{i}",
                    shape=Sphere(radius=0.05),
                    movable=False,
                    collide=False,
                    dynamics=Static(),
                    action_size=agent_action_dim,
                    u_range=u_range,
                )
            )
        self.agent_index = {agent.name: i for i, agent in enumerate(world.agents)}

        self.state = torch.zeros(batch_dim, self.instance.state_dim, dtype=torch.float64, device=device)
        self.time = torch.zeros(batch_dim, dtype=torch.long, device=device)  # k, per env
        self.stage_cost = torch.zeros(batch_dim, dtype=torch.float64, device=device)
        self.agent_costs = torch.zeros(batch_dim, n_agents, dtype=torch.float64, device=device)  # own_terms
        self._observations = None
        return world

    def reset_world_at(self, env_index: int | None = None):
        envs = slice(None) if env_index is None else env_index
        bound = self.instance.initial_state_bound
        self.state[envs] = self._uniform(self.state[envs].shape, bound)
        self.time[envs] = 0
        self.stage_cost[envs] = 0.0
        self.agent_costs[envs] = 0.0
        self._observations = None

    def _uniform(self, shape, bound: float) -> Tensor:
        return (2 * torch.rand(shape, dtype=torch.float64, device=self.world.device) - 1) * bound

    def pre_step(self):
        action = torch.cat([agent.action.u for agent in self.world.agents], dim=-1).to(torch.float64)
        cost = self.game.stage_cost(self.state, action, self.time)
        if self.reward_split == "own_terms":
            agent_costs = self.game.agent_stage_costs(self.state, action, self.time)
        noise = self._uniform(self.state.shape, self.instance.noise_bound)
        self.state = self.game.next_state(self.state, action, noise)
        self.time = self.time + 1
        last = self.time == self.instance.horizon
        if last.any():  # the terminal cost's mask costs an eigendecomposition with the proximity graph
            cost = cost + torch.where(last, self.game.terminal_cost(self.state), 0.0)
            if self.reward_split == "own_terms":
                agent_costs = agent_costs + torch.where(last[:, None], self.game.agent_terminal_costs(self.state), 0.0)
        self.stage_cost = cost
        if self.reward_split == "own_terms":
            self.agent_costs = agent_costs
        self._observations = None

    def observation(self, agent: Agent) -> dict:
        # Built once per step for every agent, then sliced: VMAS asks agent by agent.
        if self._observations is None:
            self._observations = self.game.observations(self.state, self.time, self.observe_time)
        i = self.agent_index[agent.name]
        return {key: value[:, i] for key, value in self._observations.items()}

    def reward(self, agent: Agent) -> Tensor:
        if self.reward_split == "own_terms":
            return (-self.reward_scale * self.agent_costs[:, self.agent_index[agent.name]]).float()
        return (-self.reward_scale * self.stage_cost / self.instance.n_agents).float()

    def done(self) -> Tensor:
        return self.time >= self.instance.horizon

    def info(self, agent: Agent) -> dict:
        return {"stage_cost": self.stage_cost.float()}


def _quadratic(v: Tensor, matrices: Tensor) -> Tensor:
    """v^T A v per env: v [batch, n], matrices [batch, n, n]."""
    return torch.einsum("bi,bij,bj->b", v, matrices, v)


def _terms_involving(v: Tensor, matrices: Tensor, n_agents: int) -> Tensor:
    """Per agent i, the terms v_a A_ab v_b of v^T A v with a or b in agent i's block (A
    symmetric): 2 v_i^T (A v)_i - v_i^T A_ii v_i, [batch, N]."""
    blocks = v.view(v.shape[0], n_agents, -1)  # [batch, N, block]
    size = blocks.shape[-1]
    rows = (blocks * (matrices @ v.unsqueeze(-1)).view_as(blocks)).sum(-1)  # v_i^T (A v)_i
    diagonal = matrices.view(v.shape[0], n_agents, size, n_agents, size).diagonal(dim1=1, dim2=3)  # [b, s, s, N]
    own = torch.einsum("bni,bijn,bnj->bn", blocks, diagonal, blocks)  # v_i^T A_ii v_i
    return 2 * rows - own
