"""Random instances of the distributed linear quadratic regulation game.

Reproduces the game of the paper's Section ``subsec:lqr_results``, itself taken
from Furieri, Zheng and Kamgarpour, "Learning the globally optimal distributed
LQ regulator" (L4DC 2020). ``N`` agents with state ``x_i`` and action ``u_i``
evolve as

    x_i(k + 1) = x_i(k) + b_i u_i(k) + w_i(k),    k = 0, ..., K - 1,

with ``w_i(k)`` uniform in ``[-noise_bound, noise_bound]`` and ``x_i(0)``
uniform in ``[-initial_state_bound, initial_state_bound]`` (componentwise). The
cost of one episode is

    sum_{k=0}^{K-1} [x(k)^T M(k) x(k) + u(k)^T R(k) u(k)] + x(K)^T M(K) x(K).

A communication graph with adjacency ``W(k)`` (symmetric, ones on the diagonal)
is attached to every time step. Agent ``i``'s action at time ``k`` may only
depend on the state of agent ``j`` when ``W(k)[i, j] = 1``; in the sparse-cost
variant the cost matrices are masked by the same graph.

Stacked vectors order the agents first: ``x = [x_1, ..., x_N]`` with each
``x_i`` of length ``agent_state_dim``. A feedback gain sequence has shape
``[K, N * agent_action_dim, N * agent_state_dim]`` and acts as
``u(k) = -gains[k] @ x(k)``.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import numpy as np

GraphKind = Literal["sparse", "static_sparse", "complete"]
_GRAPH_KINDS = ("sparse", "static_sparse", "complete")


def _frozen_array(values: np.ndarray) -> np.ndarray:
    array = np.array(values, dtype=float)
    array.setflags(write=False)
    return array


def _random_orthogonal(dim: int, rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.standard_normal((dim, dim)))
    # Fixing the column signs makes Q Haar-distributed instead of biased by QR's convention.
    return q * np.sign(np.diag(r))


def _random_spd(
    dim: int, eigenvalue_range: tuple[float, float], rng: np.random.Generator
) -> np.ndarray:
    q = _random_orthogonal(dim, rng)
    eigenvalues = rng.uniform(*eigenvalue_range, size=dim)
    matrix = (q * eigenvalues) @ q.T
    return 0.5 * (matrix + matrix.T)


def _mask_keeping_definiteness(
    matrix: np.ndarray, mask: np.ndarray, min_eigenvalue: float
) -> np.ndarray:
    """Elementwise mask, then shift the diagonal back up to ``min_eigenvalue``.

    The Hadamard product of a positive definite matrix with a 0/1 adjacency is
    not positive definite in general (the adjacency itself is indefinite), and
    an indefinite ``R(k)`` would make the regulation problem unbounded. The mask
    keeps the diagonal, so a diagonal shift restores definiteness without
    breaking the sparsity pattern.
    """
    masked = matrix * mask
    smallest = np.linalg.eigvalsh(masked)[0]
    if smallest < min_eigenvalue:
        masked = masked + (min_eigenvalue - smallest) * np.eye(matrix.shape[0])
    return masked


def _random_adjacency(
    n_agents: int, edge_probability: float, rng: np.random.Generator
) -> np.ndarray:
    upper = np.triu(rng.random((n_agents, n_agents)) < edge_probability, k=1)
    return (upper | upper.T | np.eye(n_agents, dtype=bool)).astype(float)


def _require_positive_int(name: str, value: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")


@dataclasses.dataclass(frozen=True, eq=False)
class LqrInstance:
    """One instance of the game; arrays are stored as read-only float copies.

    Attributes:
        state_matrix: ``A``, shape ``[N n_x, N n_x]`` (the identity in the paper).
        input_matrix: ``B``, block diagonal with blocks ``b_i``, shape ``[N n_x, N n_u]``.
        state_cost: ``M(k)`` for ``k = 0..K``, shape ``[K + 1, N n_x, N n_x]``.
        input_cost: ``R(k)`` for ``k = 0..K-1``, shape ``[K, N n_u, N n_u]``.
        adjacency: ``W(k)`` for ``k = 0..K``, shape ``[K + 1, N, N]``.
        noise_bound: half-width of the uniform process noise.
        initial_state_bound: half-width of the uniform initial state.
        agent_state_dim: ``n_x``.
        agent_action_dim: ``n_u``.
    """

    state_matrix: np.ndarray
    input_matrix: np.ndarray
    state_cost: np.ndarray
    input_cost: np.ndarray
    adjacency: np.ndarray
    noise_bound: float
    initial_state_bound: float
    agent_state_dim: int = 1
    agent_action_dim: int = 1

    def __post_init__(self) -> None:
        for name in ("state_matrix", "input_matrix", "state_cost", "input_cost", "adjacency"):
            object.__setattr__(self, name, _frozen_array(getattr(self, name)))
        _require_positive_int("agent_state_dim", self.agent_state_dim)
        _require_positive_int("agent_action_dim", self.agent_action_dim)
        for name in ("noise_bound", "initial_state_bound"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be finite and non-negative, got {value!r}")
        self._validate_shapes()
        self._validate_adjacency()
        self._validate_costs()

    def _validate_shapes(self) -> None:
        if self.adjacency.ndim != 3 or self.adjacency.shape[1] != self.adjacency.shape[2]:
            raise ValueError(f"adjacency must have shape [K + 1, N, N], got {self.adjacency.shape}")
        horizon_plus_one, n_agents, _ = self.adjacency.shape
        if horizon_plus_one < 2:
            raise ValueError(f"adjacency must cover a horizon of at least 1, got {self.adjacency.shape}")
        n_x = n_agents * self.agent_state_dim
        n_u = n_agents * self.agent_action_dim
        horizon = horizon_plus_one - 1
        expected = {
            "state_matrix": (n_x, n_x),
            "input_matrix": (n_x, n_u),
            "state_cost": (horizon + 1, n_x, n_x),
            "input_cost": (horizon, n_u, n_u),
        }
        for name, shape in expected.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {getattr(self, name).shape}")

    def _validate_adjacency(self) -> None:
        w = self.adjacency
        if not np.all((w == 0) | (w == 1)):
            raise ValueError("adjacency must contain only zeros and ones")
        if not np.array_equal(w, np.swapaxes(w, 1, 2)):
            raise ValueError("adjacency must be symmetric at every time step")
        if not np.all(np.diagonal(w, axis1=1, axis2=2) == 1):
            raise ValueError("adjacency must have ones on the diagonal (agents see themselves)")

    def _validate_costs(self) -> None:
        # Riccati recursion and expected costs assume convex stage costs with R(k) > 0.
        for name, smallest_allowed, kind in (
            ("state_cost", -1e-12, "positive semidefinite"),
            ("input_cost", np.finfo(float).tiny, "positive definite"),
        ):
            matrices = getattr(self, name)
            if not np.allclose(matrices, np.swapaxes(matrices, 1, 2), rtol=0, atol=1e-12):
                raise ValueError(f"{name} must be symmetric at every time step")
            smallest = np.linalg.eigvalsh(matrices)[:, 0].min()
            if smallest < smallest_allowed:
                raise ValueError(f"{name} must be {kind}, smallest eigenvalue is {smallest!r}")

    @classmethod
    def random(
        cls,
        n_agents: int = 5,
        horizon: int = 30,
        seed: int = 0,
        graph: GraphKind = "sparse",
        edge_probability: float = 0.3,
        sparse_cost: bool = True,
        agent_state_dim: int = 1,
        agent_action_dim: int = 1,
        eigenvalue_range: tuple[float, float] = (0.2, 1.0),
        input_gain_range: tuple[float, float] = (0.0, 1.0),
        noise_bound: float = 1e-3,
        initial_state_bound: float = 0.1,
    ) -> LqrInstance:
        """Sample an instance as in ``subsec:lqr_results``.

        ``graph="sparse"`` draws an independent Erdos-Renyi graph (self-loops
        added) per time step, ``"static_sparse"`` one graph reused at every
        step, ``"complete"`` all-to-all communication. Cost matrices are
        ``Q diag(lambda) Q^T`` with Haar-random ``Q`` and ``lambda`` uniform in
        ``eigenvalue_range``. With ``sparse_cost`` they are masked by the graph
        and, where masking pushed the smallest eigenvalue below
        ``eigenvalue_range[0]``, shifted back to it on the diagonal. Input
        blocks ``b_i`` have entries uniform in ``input_gain_range``.
        """
        _require_positive_int("n_agents", n_agents)
        _require_positive_int("horizon", horizon)
        _require_positive_int("agent_state_dim", agent_state_dim)
        _require_positive_int("agent_action_dim", agent_action_dim)
        if graph not in _GRAPH_KINDS:
            raise ValueError(f"graph must be one of {_GRAPH_KINDS}, got {graph!r}")
        if not 0.0 <= edge_probability <= 1.0:
            raise ValueError(f"edge_probability must lie in [0, 1], got {edge_probability!r}")
        low, high = eigenvalue_range
        if not 0.0 < low <= high:
            raise ValueError(f"eigenvalue_range must satisfy 0 < low <= high, got {eigenvalue_range!r}")
        if not input_gain_range[0] <= input_gain_range[1]:
            raise ValueError(f"input_gain_range must satisfy low <= high, got {input_gain_range!r}")

        rng = np.random.default_rng(seed)
        n_x = n_agents * agent_state_dim
        n_u = n_agents * agent_action_dim

        agent_blocks = rng.uniform(*input_gain_range, size=(n_agents, agent_state_dim, agent_action_dim))
        input_matrix = np.zeros((n_x, n_u))
        for agent, block in enumerate(agent_blocks):
            input_matrix[
                agent * agent_state_dim : (agent + 1) * agent_state_dim,
                agent * agent_action_dim : (agent + 1) * agent_action_dim,
            ] = block

        if graph == "complete":
            adjacency = np.ones((horizon + 1, n_agents, n_agents))
        elif graph == "static_sparse":
            shared_graph = _random_adjacency(n_agents, edge_probability, rng)
            adjacency = np.repeat(shared_graph[None], horizon + 1, axis=0)
        else:
            adjacency = np.stack(
                [_random_adjacency(n_agents, edge_probability, rng) for _ in range(horizon + 1)]
            )

        state_cost = np.stack([_random_spd(n_x, eigenvalue_range, rng) for _ in range(horizon + 1)])
        input_cost = np.stack([_random_spd(n_u, eigenvalue_range, rng) for _ in range(horizon)])
        if sparse_cost:
            state_block = np.ones((agent_state_dim, agent_state_dim))
            action_block = np.ones((agent_action_dim, agent_action_dim))
            state_cost = np.stack(
                [
                    _mask_keeping_definiteness(m, np.kron(w, state_block), low)
                    for m, w in zip(state_cost, adjacency)
                ]
            )
            input_cost = np.stack(
                [
                    _mask_keeping_definiteness(r, np.kron(w, action_block), low)
                    for r, w in zip(input_cost, adjacency)
                ]
            )

        return cls(
            state_matrix=np.eye(n_x),
            input_matrix=input_matrix,
            state_cost=state_cost,
            input_cost=input_cost,
            adjacency=adjacency,
            noise_bound=noise_bound,
            initial_state_bound=initial_state_bound,
            agent_state_dim=agent_state_dim,
            agent_action_dim=agent_action_dim,
        )

    @property
    def n_agents(self) -> int:
        return self.adjacency.shape[1]

    @property
    def horizon(self) -> int:
        return self.input_cost.shape[0]

    @property
    def state_dim(self) -> int:
        return self.state_matrix.shape[0]

    @property
    def action_dim(self) -> int:
        return self.input_matrix.shape[1]

    @property
    def gain_shape(self) -> tuple[int, int, int]:
        return (self.horizon, self.action_dim, self.state_dim)

    @property
    def initial_state_covariance(self) -> np.ndarray:
        """Covariance of ``x(0)``: a uniform on ``[-a, a]`` has variance ``a^2 / 3``."""
        return (self.initial_state_bound**2 / 3.0) * np.eye(self.state_dim)

    @property
    def noise_covariance(self) -> np.ndarray:
        return (self.noise_bound**2 / 3.0) * np.eye(self.state_dim)

    def gain_sparsity_mask(self, k: int) -> np.ndarray:
        """Allowed entries of ``K(k)``: agent i's action may use agent j's state iff ``W(k)[i, j] = 1``."""
        if not 0 <= k < self.horizon:
            raise ValueError(f"k must lie in [0, {self.horizon - 1}], got {k!r}")
        block = np.ones((self.agent_action_dim, self.agent_state_dim), dtype=bool)
        return np.kron(self.adjacency[k].astype(bool), block)

    def gain_sparsity_masks(self) -> np.ndarray:
        """``gain_sparsity_mask(k)`` stacked over ``k = 0..K-1``, shape ``gain_shape``."""
        return np.stack([self.gain_sparsity_mask(k) for k in range(self.horizon)])

    def _check_gains(self, gains: np.ndarray) -> np.ndarray:
        gains = np.asarray(gains, dtype=float)
        if gains.shape[-3:] != self.gain_shape:
            raise ValueError(f"gains must end with shape {self.gain_shape}, got {gains.shape}")
        return gains

    def sample_episode_randomness(
        self, batch_shape: tuple[int, ...], rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """Initial states ``[*batch_shape, N n_x]`` and disturbances ``[K, *batch_shape, N n_x]``.

        Kept separate from the simulation so that several gain sequences can be
        scored on the same episodes (common random numbers).
        """
        initial_states = rng.uniform(
            -self.initial_state_bound, self.initial_state_bound, size=(*batch_shape, self.state_dim)
        )
        disturbances = rng.uniform(
            -self.noise_bound, self.noise_bound, size=(self.horizon, *batch_shape, self.state_dim)
        )
        return initial_states, disturbances

    def simulate_cost(
        self, gains: np.ndarray, initial_states: np.ndarray, disturbances: np.ndarray
    ) -> np.ndarray:
        """Episode costs under ``u(k) = -gains[..., k, :, :] x(k)``.

        Leading dimensions of ``gains`` (before the last three) broadcast with
        the batch dimensions of ``initial_states``, so one call can score many
        gain sequences on many episodes.
        """
        gains = self._check_gains(gains)
        states = np.asarray(initial_states, dtype=float)
        cost = np.zeros(np.broadcast_shapes(gains.shape[:-3], states.shape[:-1]))
        for k in range(self.horizon):
            actions = -(gains[..., k, :, :] @ states[..., None])[..., 0]
            cost = cost + np.einsum("...i,ij,...j->...", states, self.state_cost[k], states)
            cost = cost + np.einsum("...i,ij,...j->...", actions, self.input_cost[k], actions)
            states = states @ self.state_matrix.T + actions @ self.input_matrix.T + disturbances[k]
        return cost + np.einsum("...i,ij,...j->...", states, self.state_cost[self.horizon], states)

    def rollout_cost(self, gains: np.ndarray, n_episodes: int, rng: np.random.Generator) -> np.ndarray:
        """Costs of ``n_episodes`` sampled episodes under one gain sequence, shape ``[n_episodes]``."""
        _require_positive_int("n_episodes", n_episodes)
        gains = self._check_gains(gains)
        if gains.ndim != 3:
            raise ValueError(f"gains must have shape {self.gain_shape}, got {gains.shape}")
        initial_states, disturbances = self.sample_episode_randomness((n_episodes,), rng)
        return self.simulate_cost(gains, initial_states, disturbances)

    def expected_cost(self, gains: np.ndarray) -> float:
        """Exact expected episode cost of a linear time-varying gain sequence.

        With zero-mean ``x(0)`` and noise, ``Sigma(k) = E[x(k) x(k)^T]`` obeys
        ``Sigma(k+1) = (A - B K(k)) Sigma(k) (A - B K(k))^T + Sigma_w`` and the
        stage cost expectation is ``tr((M(k) + K(k)^T R(k) K(k)) Sigma(k))``.
        Destabilizing gains may overflow to ``inf`` or ``nan``; that is
        returned as is so callers can detect divergence.
        """
        gains = self._check_gains(gains)
        if gains.ndim != 3:
            raise ValueError(f"gains must have shape {self.gain_shape}, got {gains.shape}")
        second_moment = self.initial_state_covariance
        noise_covariance = self.noise_covariance
        total = 0.0
        with np.errstate(over="ignore", invalid="ignore"):
            for k in range(self.horizon):
                gain = gains[k]
                stage_weight = self.state_cost[k] + gain.T @ self.input_cost[k] @ gain
                total += float(np.sum(stage_weight * second_moment))
                closed_loop = self.state_matrix - self.input_matrix @ gain
                second_moment = closed_loop @ second_moment @ closed_loop.T + noise_covariance
            total += float(np.sum(self.state_cost[self.horizon] * second_moment))
        return total
