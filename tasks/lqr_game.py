"""The distributed linear quadratic regulation game of the paper's Section ``subsec:lqr_results``
as a VMAS scenario.

N teams of one agent; agent i has state x_i and action u_i (scalars by default) and

    x(k + 1) = x(k) + B u(k) + w(k),   w ~ U[-1e-3, 1e-3],   x(0) ~ U[-0.1, 0.1],

for k = 0, ..., K - 1 (B block diagonal with the agents' b_i). One *instance* (b, M(k), R(k),
W(k)) comes from ``LqrInstance.random(seed=instance_seed)`` through :func:`game_instance`, which
the experiment calls too, so every method plays the same game; x(0) and w vary per episode.

VMAS needs physical agents, so the agents here are immovable, non-colliding bodies that only
carry actions: the game state lives in float64 tensors of this scenario and advances once per
env step in ``pre_step``; the bodies' positions mean nothing.

Cost and reward. The team cost of step k is c(k) = x(k)^T M(k) x(k) + u(k)^T R(k) u(k), plus
x(K)^T M(K) x(K) on the last step, with the instance's sparse costs M(k) (.) W(k), R(k) (.) W(k)
(masked by the *known* graph, whatever ``graph`` says). Every agent gets reward -c(k) / N: the
rewards sum to -c(k) and each agent's return is the team's, so the game stays the cooperative
one the LQR and zeroth-order baselines minimise. (An x_i (M x)_i split would also sum to -c(k),
but then agent i would count the cross terms M_ij x_i x_j once instead of twice, and the
agents' equilibrium would not be the team optimum.) ``info["stage_cost"]`` is c(k) per env.

Communication graph (who agent i observes at step k), ``graph``:

- ``known``: the instance's random sparse W(k), the graph the cost is masked by;
- ``proximity``: (i, j) linked iff |x_i(k) - x_j(k)| < ``proximity_radius`` (0.2 in the paper).
  Only the observations change: the cost keeps the known W(k) mask, so that both variants play
  the game the baselines solve. Masking the cost by the proximity graph instead would make it
  state-dependent (no longer the instance's quadratic game, so the LQR optimum would not bound
  it) and could make R(k) indefinite, letting agents lower the cost with large actions.

Observation of agent i (a dict, so BenchMARL's ``attention_gain`` picks its structured layout):
``own_state`` [X], ``neighbour_states`` [N - 1, X] (the other agents in index order, zero where
not neighbours) and ``neighbour_mask`` [N - 1] (1.0 for neighbours).

Actions: continuous, clamped by VMAS to [-u_range, u_range]. The default u_range = 10 is far
above the actions this game needs (|u| well below 1 for |x| <= 0.1 and b_i <= 1), so the clamp
only guards against diverging policies and never shapes a reasonable one.
"""

from __future__ import annotations

import torch
from torch import Tensor
from vmas.simulator.core import Agent, Sphere, World
from vmas.simulator.dynamics.static import Static
from vmas.simulator.scenario import BaseScenario

from benchmarl_gaingain.baselines.lqr_instance import LqrInstance

GRAPHS = ("known", "proximity")


def game_instance(
    horizon: int,
    n_agents: int = 5,
    instance_seed: int = 0,
    agent_state_dim: int = 1,
    agent_action_dim: int = 1,
) -> LqrInstance:
    """The instance that the scenario with these options plays."""
    return LqrInstance.random(
        n_agents=n_agents,
        horizon=horizon,
        seed=instance_seed,
        agent_state_dim=agent_state_dim,
        agent_action_dim=agent_action_dim,
    )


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
        u_range: float = 10.0,
    ) -> World:
        if graph not in GRAPHS:
            raise ValueError(f"lqr_game graph={graph!r}: expected one of {GRAPHS}")
        if not proximity_radius > 0:
            raise ValueError(f"lqr_game proximity_radius={proximity_radius!r}: expected a distance > 0")
        if not u_range > 0:
            raise ValueError(f"lqr_game u_range={u_range!r}: expected a bound > 0")
        self.instance = game_instance(horizon, n_agents, instance_seed, agent_state_dim, agent_action_dim)
        self.graph = graph
        self.proximity_radius = proximity_radius

        def game_tensor(array) -> Tensor:
            return torch.tensor(array, dtype=torch.float64, device=device)

        self.input_matrix = game_tensor(self.instance.input_matrix)  # [N X, N U]
        self.state_cost = game_tensor(self.instance.state_cost)  # [K + 1, N X, N X]
        self.input_cost = game_tensor(self.instance.input_cost)  # [K, N U, N U]
        self.adjacency = game_tensor(self.instance.adjacency).bool()  # [K + 1, N, N]
        # others[i] lists the agents other than i, in index order: the neighbour slots of agent i.
        everyone = torch.arange(n_agents, device=device)
        self.others = everyone.expand(n_agents, -1)[everyone[:, None] != everyone].view(n_agents, -1)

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
        self._observations = None
        return world

    def reset_world_at(self, env_index: int | None = None):
        envs = slice(None) if env_index is None else env_index
        bound = self.instance.initial_state_bound
        self.state[envs] = self._uniform(self.state[envs].shape, bound)
        self.time[envs] = 0
        self.stage_cost[envs] = 0.0
        self._observations = None

    def _uniform(self, shape, bound: float) -> Tensor:
        return (2 * torch.rand(shape, dtype=torch.float64, device=self.world.device) - 1) * bound

    def pre_step(self):
        action = torch.cat([agent.action.u for agent in self.world.agents], dim=-1).to(torch.float64)
        x, k = self.state, self.time
        cost = _quadratic(x, self.state_cost[k]) + _quadratic(action, self.input_cost[k])
        self.state = x + action @ self.input_matrix.T + self._uniform(x.shape, self.instance.noise_bound)
        self.time = k + 1
        horizon = self.instance.horizon
        terminal = _quadratic(self.state, self.state_cost[self.time.clamp(max=horizon)])
        self.stage_cost = cost + torch.where(self.time == horizon, terminal, 0.0)
        self._observations = None

    def _communication_graph(self) -> Tensor:
        """Adjacency of the communication graph at the current step, [batch, N, N] bool."""
        if self.graph == "known":
            return self.adjacency[self.time]
        states = self.state.view(self.state.shape[0], self.instance.n_agents, -1)
        return torch.cdist(states, states) < self.proximity_radius

    def _observe(self) -> dict:
        n_agents = self.instance.n_agents
        states = self.state.view(-1, n_agents, self.instance.agent_state_dim)  # [batch, N, X]
        linked = self._communication_graph()[:, torch.arange(n_agents, device=states.device)[:, None], self.others]
        neighbour_states = torch.where(linked.unsqueeze(-1), states[:, self.others], 0.0)
        return {
            "own_state": states.float(),  # [batch, N, X]
            "neighbour_states": neighbour_states.float(),  # [batch, N, N - 1, X]
            "neighbour_mask": linked.float(),  # [batch, N, N - 1]
        }

    def observation(self, agent: Agent) -> dict:
        # Built once per step for every agent, then sliced: VMAS asks agent by agent.
        if self._observations is None:
            self._observations = self._observe()
        i = self.agent_index[agent.name]
        return {key: value[:, i] for key, value in self._observations.items()}

    def reward(self, agent: Agent) -> Tensor:
        return (-self.stage_cost / self.instance.n_agents).float()

    def done(self) -> Tensor:
        return self.time >= self.instance.horizon

    def info(self, agent: Agent) -> dict:
        return {"stage_cost": self.stage_cost.float()}


def _quadratic(v: Tensor, matrices: Tensor) -> Tensor:
    """v^T A v per env: v [batch, n], matrices [batch, n, n]."""
    return torch.einsum("bi,bij,bj->b", v, matrices, v)
