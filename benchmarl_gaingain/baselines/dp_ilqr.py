"""Centralized and distributed potential iLQR for the multi-robot navigation game.

Reference: Williams, Chen, Mehr (2023), "Distributed potential iLQR: scalable
game-theoretic trajectory planning for multi-agent interactions".

Each robot is a unicycle with state [p_x, p_y, v, theta] and control
[a, omega].  Robot i minimises

    J_i = sum_{k<K} |x_i(k) - g_i|_M^2 + |u_i(k)|_R^2 + |x_i(K) - g_i|_{M_K}^2
          + sum_{k<=K} sum_{j != i} C(d_ij(k)),
    C(d) = beta * (d - d_prox)^2 if d < d_prox else 0.

The proximity term is applied at every state, the terminal one included, so a
plan cannot end inside another robot's disc.  Because C(d_ij) appears
identically in J_i and J_j, the game is a potential game with potential

    Phi = sum_i (goal and control terms of J_i) + sum_{i<j} sum_k C(d_ij(k)),

and a minimiser of Phi is a Nash equilibrium.  Centralized potential iLQR
minimises Phi over all robots jointly; the distributed variant minimises it
over each robot's interaction neighbourhood and keeps the robot's own share.

All arithmetic is float64.  Costs and derivatives are torch, vectorised over
time and robots; derivatives are analytic (the tests check them against
finite differences and autograd) because autograd through a 100-step horizon
costs more than the whole backward pass.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import NamedTuple, Sequence

import numpy as np
import torch
from scipy.linalg import lapack

DTYPE = torch.float64
STATE_DIM = 4
CONTROL_DIM = 2

# Goals fix position and speed (the robot should stop there) but not heading:
# any final orientation is acceptable, so theta carries no weight.
_GOAL_STATE_WEIGHTS = (1.0, 1.0, 1.0, 0.0)


def unicycle_jacobians(x: torch.Tensor, dt: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Jacobians of ``unicycle_step`` at states x [..., 4]: A = d x(k+1) / d x(k) [..., 4, 4] and
    B = d x(k+1) / d u(k) [..., 4, 2] (B does not depend on the state)."""
    v, theta = x[..., 2], x[..., 3]
    A = torch.eye(STATE_DIM, dtype=x.dtype).repeat(*x.shape[:-1], 1, 1)
    A[..., 0, 2] = dt * torch.cos(theta)
    A[..., 0, 3] = -dt * v * torch.sin(theta)
    A[..., 1, 2] = dt * torch.sin(theta)
    A[..., 1, 3] = dt * v * torch.cos(theta)
    B = torch.zeros(*x.shape[:-1], STATE_DIM, CONTROL_DIM, dtype=x.dtype)
    B[..., 2, 0] = B[..., 3, 1] = dt
    return A, B


def _goal_weight(scale: float) -> torch.Tensor:
    return scale * torch.diag(torch.tensor(_GOAL_STATE_WEIGHTS, dtype=DTYPE))


def unicycle_step(x, u, dt: float):
    """Explicit Euler step of unicycles, x [..., 4], u [..., 2] -> [..., 4].

    Accepts torch tensors or NumPy arrays (the iLQR forward pass runs in NumPy).
    """
    array_library = torch if isinstance(x, torch.Tensor) else np
    v, theta = x[..., 2], x[..., 3]
    rates = array_library.stack(
        (v * array_library.cos(theta), v * array_library.sin(theta), u[..., 0], u[..., 1]), axis=-1
    )
    return x + dt * rates


@dataclass(frozen=True)
class NavigationProblem:
    """One instance of the navigation game.

    x0, goals: [N, 4] start and goal states.  M, R, M_terminal are per-robot
    weights shared by all robots.

    The hinge C has zero slope at d_prox, so an optimal plan always grazes
    the disc: a pair that has to pass close settles where the pair gradient
    2 beta (d_prox - d) balances the goal terms, i.e. a penetration of order
    1 / beta.  The default beta = 200 is the proximity weight of the public
    DP-iLQR code (labicon/dp-ilqr, ``GameCost.PROX_WEIGHT``): on the 7-robot
    evaluation instances DP-iLQR then passes at least 0.40 m apart (1e4 keeps
    that to a few millimetres).  A stiffer hinge is no harder for iLQR, which
    knows every robot's plan, but it is for a learned policy that, with
    r_comm = d_prox, sees a neighbour only once inside its disc: at beta = 1e4
    contacts outweighed the goal terms and MAPPO did not learn (README,
    navigation).
    """

    x0: torch.Tensor
    goals: torch.Tensor
    dt: float = 0.05
    horizon: int = 100
    M: torch.Tensor = field(default_factory=lambda: _goal_weight(1.0))
    R: torch.Tensor = field(default_factory=lambda: torch.eye(CONTROL_DIM, dtype=DTYPE))
    M_terminal: torch.Tensor = field(default_factory=lambda: _goal_weight(100.0))
    beta: float = 200.0
    d_prox: float = 0.5

    @property
    def n_agents(self) -> int:
        return self.x0.shape[0]

    def subproblem(self, agents: Sequence[int]) -> NavigationProblem:
        """The game restricted to `agents`; pair costs with outsiders vanish."""
        index = torch.as_tensor(list(agents), dtype=torch.long)
        return replace(self, x0=self.x0[index], goals=self.goals[index])

    def rollout(self, us: torch.Tensor) -> torch.Tensor:
        """us [..., K, N, 2] -> xs [..., K+1, N, 4] from x0."""
        x = self.x0.expand(*us.shape[:-3], *self.x0.shape)
        xs = [x]
        for k in range(us.shape[-3]):
            x = unicycle_step(x, us[..., k, :, :], self.dt)
            xs.append(x)
        return torch.stack(xs, dim=-3)

    def pair_distances(self, xs: torch.Tensor) -> torch.Tensor:
        """Position distances [..., T, N, N] between all robots at each state."""
        positions = xs[..., :2]
        return torch.linalg.vector_norm(positions.unsqueeze(-2) - positions.unsqueeze(-3), dim=-1)

    def _pair_cost_matrix(self, xs: torch.Tensor) -> torch.Tensor:
        """C(d_ij) summed over time, [..., N, N], zero on the diagonal."""
        penetration = torch.clamp(self.d_prox - self.pair_distances(xs), min=0.0)
        off_diagonal = ~torch.eye(self.n_agents, dtype=torch.bool)
        return (self.beta * penetration.square() * off_diagonal).sum(dim=-3)

    def cost_terms(self, xs: torch.Tensor, us: torch.Tensor) -> dict[str, torch.Tensor]:
        """Each robot's cost J_i by term, [..., N] each: goal error at steps k < K (running), at
        step K (terminal), control effort, and pair costs (each pair charged to both robots)."""
        errors = xs - self.goals
        return {
            "running": torch.einsum("...kni,ij,...knj->...n", errors[..., :-1, :, :], self.M, errors[..., :-1, :, :]),
            "terminal": torch.einsum("...ni,ij,...nj->...n", errors[..., -1, :, :], self.M_terminal, errors[..., -1, :, :]),
            "effort": torch.einsum("...kni,ij,...knj->...n", us, self.R, us),
            "pair": self._pair_cost_matrix(xs).sum(dim=-1),
        }

    def goal_costs(self, xs: torch.Tensor, us: torch.Tensor) -> torch.Tensor:
        """Goal and control terms of each robot's cost, [..., N]."""
        terms = self.cost_terms(xs, us)
        return terms["running"] + terms["terminal"] + terms["effort"]

    def agent_costs(self, xs: torch.Tensor, us: torch.Tensor) -> torch.Tensor:
        """Individual costs J_i, [..., N]; each pair cost is charged to both robots."""
        return sum(self.cost_terms(xs, us).values())

    def potential(self, xs: torch.Tensor, us: torch.Tensor) -> torch.Tensor:
        """Game potential, [...]; each pair cost is counted once."""
        pair_total = 0.5 * self._pair_cost_matrix(xs).sum(dim=(-2, -1))
        return self.goal_costs(xs, us).sum(dim=-1) + pair_total

    def linearize(self, xs: torch.Tensor, us: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Joint Jacobians of the step at every time, A [K, 4N, 4N], B [K, 4N, 2N].

        The joint state stacks the robots' states, robot-major.
        """
        local_a, local_b = unicycle_jacobians(xs[:-1], self.dt)
        return _block_diagonal(local_a), _block_diagonal(local_b)

    def quadratize(
        self, xs: torch.Tensor, us: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Gradient and Gauss-Newton Hessian of the potential per time step.

        Returns l_x [K+1, 4N], l_u [K, 2N], l_xx [K+1, 4N, 4N], l_uu [2N, 2N]
        (time-invariant).  The control and state terms never mix, so l_ux = 0.
        The gradient is exact.  For the pair terms the Hessian keeps only
        2 beta grad(d) grad(d)^T: the exact one adds a tangential curvature
        2 beta (d - d_prox) / d that is negative inside the disc and unbounded
        as d -> 0, and with it iLQR needed mu ~ 1e3 and about twice the
        iterations on 7 robots.  The goal terms are quadratic, hence exact.
        """
        n = self.n_agents
        weights = torch.cat((self.M.expand(xs.shape[0] - 1, STATE_DIM, STATE_DIM), self.M_terminal.unsqueeze(0)))
        weights_sym = weights + weights.transpose(-1, -2)
        errors = xs - self.goals
        goal_grad = torch.einsum("kij,knj->kni", weights_sym, errors)
        goal_hess = _block_diagonal(weights_sym.unsqueeze(1).expand(-1, n, STATE_DIM, STATE_DIM))

        positions = xs[..., :2]
        offsets = positions.unsqueeze(-2) - positions.unsqueeze(-3)
        distances = torch.linalg.vector_norm(offsets, dim=-1)
        off_diagonal = ~torch.eye(n, dtype=torch.bool)
        active = (distances < self.d_prox) & off_diagonal
        safe_distances = torch.where(active, distances.clamp(min=1e-9), torch.ones_like(distances))
        # d/dp_i of beta (d - d_prox)^2 is 2 beta (d - d_prox) e_ij with unit e_ij.
        slack_ratio = torch.where(active, (distances - self.d_prox) / safe_distances, torch.zeros_like(distances))
        pair_grad = 2.0 * self.beta * (slack_ratio.unsqueeze(-1) * offsets).sum(dim=-2)
        units = offsets / safe_distances.unsqueeze(-1)
        outer = units.unsqueeze(-1) * units.unsqueeze(-2)
        pair_block = 2.0 * self.beta * active[..., None, None] * outer
        # Robot i's block gathers all its pairs; the (i, j) block is the negated pair block.
        own_blocks = torch.eye(n, dtype=DTYPE)[None, :, None, :, None] * pair_block.sum(dim=2).unsqueeze(-2)
        position_hess = own_blocks - pair_block.permute(0, 1, 3, 2, 4)

        l_x = goal_grad.clone()
        l_x[..., :2] += pair_grad
        l_xx = goal_hess.view(-1, n, STATE_DIM, n, STATE_DIM).clone()
        l_xx[:, :, :2, :, :2] += position_hess
        l_u = 2.0 * (us @ self.R.T).reshape(us.shape[0], -1)
        l_uu = _block_diagonal((self.R + self.R.T).expand(n, CONTROL_DIM, CONTROL_DIM))
        return l_x.reshape(xs.shape[0], -1), l_u, l_xx.reshape(xs.shape[0], n * STATE_DIM, n * STATE_DIM), l_uu


def _block_diagonal(blocks: torch.Tensor) -> torch.Tensor:
    """[..., N, r, c] per-robot blocks -> [..., N r, N c] block-diagonal matrix."""
    *batch, n, rows, cols = blocks.shape
    eye = torch.eye(n, dtype=blocks.dtype)
    full = blocks.unsqueeze(-3) * eye[:, :, None, None]
    return full.transpose(-3, -2).reshape(*batch, n * rows, n * cols)


def random_instance(
    n_agents: int, seed: int, cell_size: float = 2.0, **problem_options
) -> tuple[NavigationProblem, float]:
    """Random starts and goals in a square arena; returns (problem, arena side).

    The arena is a grid of m x m cells, m = ceil(sqrt(N)), so its side is
    cell_size * ceil(sqrt(N)) and the density of robots stays roughly
    constant as N grows.  Starts occupy N distinct random cells, goals another
    independent draw of N distinct cells; each point is jittered around its
    cell centre by at most (cell_size - d_prox) / 2 per axis, which guarantees
    that no two starts (or two goals) are closer than d_prox.  Robots start at
    rest facing their goal.  The paper normalises costs by the arena side,
    hence it is returned.
    """
    d_prox = problem_options.get("d_prox", NavigationProblem.d_prox)
    if cell_size <= d_prox:
        raise ValueError(f"cell_size {cell_size} must exceed d_prox {d_prox} to keep robots apart")
    cells_per_side = math.ceil(math.sqrt(n_agents))
    side = cell_size * cells_per_side
    jitter = 0.5 * (cell_size - d_prox)
    rng = np.random.default_rng(seed)

    def sample_points() -> np.ndarray:
        cells = rng.choice(cells_per_side**2, size=n_agents, replace=False)
        centres = cell_size * (np.stack(np.divmod(cells, cells_per_side), axis=1) + 0.5)
        return centres + rng.uniform(-jitter, jitter, size=(n_agents, 2)) - 0.5 * side

    starts, goal_positions = sample_points(), sample_points()
    headings = np.arctan2(*(goal_positions - starts)[:, ::-1].T)
    zeros = np.zeros(n_agents)
    x0 = np.column_stack((starts, zeros, headings))
    goals = np.column_stack((goal_positions, zeros, headings))
    problem = NavigationProblem(
        x0=torch.as_tensor(x0, dtype=DTYPE), goals=torch.as_tensor(goals, dtype=DTYPE), **problem_options
    )
    return problem, side



# The authors' navigation scripts draw starts and goals with dpilqr.random_setup(rel_dist=2.0,
# var=N / 2, random=True): uniform in [-N/2, N/2]^2, with random=True skipping the 2 m separation
# that rel_dist asks for. paper_instance keeps both: uniform draws, rejected until 2 m apart.
PAPER_MIN_SEPARATION = 2.0


def paper_instance(
    n_agents: int, seed: int, min_separation: float = PAPER_MIN_SEPARATION, **problem_options
) -> tuple[NavigationProblem, float]:
    """The paper's instances (the authors' code): starts and goals uniform in the square of side
    L = N centred on the origin, every two starts (and every two goals) at least
    ``min_separation`` apart, every robot at rest with heading 0 at its start and at its goal;
    the weights M = I (heading included), M_K = 100 I, R = I unless ``problem_options`` say
    otherwise. Returns (problem, arena side L).

    Each point is drawn uniformly and redrawn while it is too close to one already placed; a
    start over (a fresh set) follows 100 failed draws, so the points are uniform on the
    admissible set. Raises if 1000 fresh sets fail (the separation does not fit the arena).
    """
    if n_agents < 1:
        raise ValueError(f"paper_instance n_agents={n_agents!r}: expected at least one robot")
    side = float(n_agents)
    rng = np.random.default_rng(seed)

    def sample_points() -> np.ndarray:
        for _ in range(1000):
            points: list[np.ndarray] = []
            for _ in range(100 * n_agents):
                point = rng.uniform(-0.5 * side, 0.5 * side, size=2)
                if all(np.hypot(*(point - other)) >= min_separation for other in points):
                    points.append(point)
                    if len(points) == n_agents:
                        return np.stack(points)
        raise ValueError(
            f"paper_instance: {n_agents} points {min_separation} m apart do not fit in a square of side {side} m"
        )

    starts, goal_positions = sample_points(), sample_points()
    zeros = np.zeros((n_agents, 2))
    options = {
        "M": torch.eye(STATE_DIM, dtype=DTYPE),
        "M_terminal": 100.0 * torch.eye(STATE_DIM, dtype=DTYPE),
        **problem_options,
    }
    problem = NavigationProblem(
        x0=torch.as_tensor(np.column_stack((starts, zeros)), dtype=DTYPE),
        goals=torch.as_tensor(np.column_stack((goal_positions, zeros)), dtype=DTYPE),
        **options,
    )
    return problem, side


@dataclass(frozen=True)
class ILQRSettings:
    """iLQR stopping rule and Levenberg-Marquardt schedule.

    All line-search step sizes are rolled out together as one batch, which
    costs about one sequential rollout; the largest step that lowers the cost
    is taken, exactly what backtracking would pick.
    """

    max_iterations: int = 100
    tol: float = 1e-4
    mu_init: float = 1e-3
    mu_min: float = 1e-6
    mu_max: float = 1e8
    mu_increase: float = 10.0
    mu_decrease: float = 0.3
    alphas: tuple[float, ...] = tuple(0.5**i for i in range(10))


class IterationRecord(NamedTuple):
    iteration: int
    cost: float
    seconds: float  # wall time of this iteration alone
    mu: float  # regularisation used by this iteration's backward pass
    accepted: bool


@dataclass
class ILQRResult:
    agents: tuple[int, ...]
    xs: torch.Tensor  # [K+1, n, 4]
    us: torch.Tensor  # [K, n, 2]
    cost: float  # potential of the solved (sub-)game
    converged: bool  # stopped on the tolerance rather than on a limit
    history: list[IterationRecord]

    @property
    def seconds_per_iteration(self) -> float:
        return sum(r.seconds for r in self.history) / max(len(self.history), 1)


# The backward and forward passes are 100 sequential steps of tiny dense
# algebra, where per-call overhead dominates: NumPy and raw LAPACK calls cost
# about 1 us against 3-12 us for the torch equivalents, which makes these two
# loops 3-4 times faster.  Everything vectorisable over time stays in torch.


def _backward_pass(A, B, l_x, l_u, l_xx, l_uu, mu):
    """Riccati recursion on NumPy arrays.

    Returns (gains [K, n_u, n_x], feedforwards [K, n_u], expected decrease of
    the full step under the quadratic model), or None if Q_uu is not positive
    definite.
    """
    steps, n_x, n_u = B.shape
    gains = np.empty((steps, n_u, n_x))
    feedforwards = np.empty((steps, n_u))
    regularised_l_uu = l_uu + mu * np.eye(n_u)
    right_hand_sides = np.empty((n_u, n_x + 1))
    p, P = l_x[-1], l_xx[-1]
    expected_decrease = 0.0
    for k in range(steps - 1, -1, -1):
        A_k, B_k = A[k], B[k]
        PA, BtP = P @ A_k, B_k.T @ P
        Q_x = l_x[k] + A_k.T @ p
        Q_u = l_u[k] + B_k.T @ p
        Q_xx = l_xx[k] + A_k.T @ PA
        Q_ux = BtP @ A_k
        Q_uu = regularised_l_uu + BtP @ B_k
        cholesky, info = lapack.dpotrf(Q_uu, lower=1, clean=0)
        if info != 0:
            return None
        right_hand_sides[:, :n_x], right_hand_sides[:, n_x] = Q_ux, Q_u
        solution, _ = lapack.dpotrs(cholesky, right_hand_sides, lower=1)
        K_k, d_k = -solution[:, :n_x], -solution[:, n_x]
        gains[k], feedforwards[k] = K_k, d_k
        # The full (non-simplified) updates stay consistent when Q_uu carries mu.
        Quu_d = Q_uu @ d_k
        expected_decrease -= d_k @ (Q_u + 0.5 * Quu_d)
        p = Q_x + K_k.T @ (Quu_d + Q_u) + Q_ux.T @ d_k
        P = Q_xx + K_k.T @ (Q_uu @ K_k + Q_ux) + Q_ux.T @ K_k
        P = 0.5 * (P + P.T)
    return gains, feedforwards, expected_decrease


def _forward_pass(problem, xs, us, gains, feedforwards, alphas):
    """Closed-loop rollouts for all step sizes at once: xs [S, K+1, n, 4], us [S, K, n, 2]."""
    n_candidates, (steps, n_agents) = alphas.shape[0], us.shape[:2]
    nominal_xs, nominal_us = xs.numpy().reshape(steps + 1, -1), us.numpy().reshape(steps, -1)
    scaled_feedforwards = alphas[:, None, None] * feedforwards
    new_xs = np.empty((n_candidates, steps + 1, nominal_xs.shape[1]))
    new_us = np.empty((n_candidates, steps, nominal_us.shape[1]))
    new_xs[:, 0] = nominal_xs[0]
    for k in range(steps):
        x = new_xs[:, k]
        u = nominal_us[k] + scaled_feedforwards[:, k] + (x - nominal_xs[k]) @ gains[k].T
        new_us[:, k] = u
        next_x = unicycle_step(
            x.reshape(n_candidates, n_agents, STATE_DIM), u.reshape(n_candidates, n_agents, CONTROL_DIM), problem.dt
        )
        new_xs[:, k + 1] = next_x.reshape(n_candidates, -1)
    return (
        torch.from_numpy(new_xs).view(n_candidates, *xs.shape),
        torch.from_numpy(new_us).view(n_candidates, *us.shape),
    )


def ilqr(
    problem: NavigationProblem,
    agents: Sequence[int] | None = None,
    us_init: torch.Tensor | None = None,
    settings: ILQRSettings = ILQRSettings(),
) -> ILQRResult:
    """Potential iLQR on the joint system of `agents` (all robots by default).

    us_init: [K, len(agents), 2] warm start, zero controls if omitted.  Only
    the pair costs among `agents` are included; the result lists the robots
    in the order of `agents`.  A failed line search (or a non-PD Q_uu) raises
    mu by `mu_increase` and retries from the same trajectory; success lowers
    it by `mu_decrease` (to 0 below mu_min).  Stops when an accepted step
    improves the cost by less than tol (relative), when no step improves it
    and the quadratic model predicts less than that, at max_iterations, or
    once mu exceeds mu_max.
    """
    agents = tuple(range(problem.n_agents)) if agents is None else tuple(agents)
    game = problem.subproblem(agents)
    us = torch.zeros(game.horizon, len(agents), CONTROL_DIM, dtype=DTYPE) if us_init is None else us_init.to(DTYPE)
    xs = game.rollout(us)
    cost = game.potential(xs, us).item()
    alphas = np.array(settings.alphas)
    mu = settings.mu_init
    history: list[IterationRecord] = []
    converged = False
    for iteration in range(settings.max_iterations):
        start = time.perf_counter()
        mu_used = mu
        A, B = game.linearize(xs, us)
        l_x, l_u, l_xx, l_uu = game.quadratize(xs, us)
        backward = _backward_pass(*(t.numpy() for t in (A, B, l_x, l_u, l_xx, l_uu)), mu)
        accepted = False
        if backward is not None:
            gains, feedforwards, expected_decrease = backward
            candidate_xs, candidate_us = _forward_pass(game, xs, us, gains, feedforwards, alphas)
            candidate_costs = game.potential(candidate_xs, candidate_us)
            improving = torch.nonzero(candidate_costs < cost)
            if improving.numel() > 0:
                best = improving[0, 0]
                new_cost = candidate_costs[best].item()
                converged = (cost - new_cost) < settings.tol * abs(cost)
                xs, us, cost, accepted = candidate_xs[best], candidate_us[best], new_cost, True
            else:
                # Near a minimum (e.g. a warm start that is already optimal)
                # rounding defeats every step; raising mu would only waste
                # iterations when the model promises nothing worth having.
                converged = expected_decrease < settings.tol * abs(cost)
        if accepted:
            mu = mu * settings.mu_decrease
            mu = 0.0 if mu < settings.mu_min else mu
        else:
            mu = max(mu * settings.mu_increase, settings.mu_min)
        history.append(IterationRecord(iteration, cost, time.perf_counter() - start, mu_used, accepted))
        if converged or mu > settings.mu_max:
            break
    return ILQRResult(agents, xs, us, cost, converged, history)


def interaction_graph(
    problem: NavigationProblem, xs: torch.Tensor, coupling_radius: float
) -> dict[int, tuple[int, ...]]:
    """Neighbours of each robot: robots that come within coupling_radius at the same time."""
    close = (problem.pair_distances(xs) < coupling_radius).any(dim=0)
    close.fill_diagonal_(False)
    return {i: tuple(torch.nonzero(close[i]).flatten().tolist()) for i in range(problem.n_agents)}


class SubproblemRecord(NamedTuple):
    agent: int
    agents: tuple[int, ...]  # the robot first, then its neighbours
    seconds: float
    history: list[IterationRecord]


@dataclass
class DPRound:
    index: int  # 0 is the prediction round, every robot alone
    potential: float  # full-game potential of the combined plan
    seconds: float
    graph: dict[int, tuple[int, ...]]
    subproblems: list[SubproblemRecord]

    @property
    def parallel_seconds(self) -> float:
        """Time of the round if every robot solved its sub-problem concurrently."""
        return max(s.seconds for s in self.subproblems)


@dataclass
class DPILQRResult:
    xs: torch.Tensor  # [K+1, N, 4]
    us: torch.Tensor  # [K, N, 2]
    potential: float
    seconds: float
    rounds: list[DPRound]

    @property
    def subproblem_seconds_per_iteration(self) -> float:
        records = [r for rnd in self.rounds for s in rnd.subproblems for r in s.history]
        return sum(r.seconds for r in records) / max(len(records), 1)


def dp_ilqr(
    problem: NavigationProblem,
    coupling_radius: float | None = None,
    max_rounds: int = 4,
    round_tol: float = 1e-3,
    settings: ILQRSettings = ILQRSettings(),
) -> DPILQRResult:
    """Distributed potential iLQR.

    Round 0 predicts every robot's plan by solving it alone (empty graph);
    this is the best guess of where robots go before they know of each
    other.  Each later round builds the interaction graph from the previous
    combined plan, solves every robot's neighbourhood game warm-started from
    that plan, keeps the robot's own controls, and re-rolls the combination
    (a robot's trajectory depends only on its own controls, so combining is
    exact).  Rounds stop once the graph no longer changes and the round
    improved the best full-game potential by less than round_tol (relative),
    or after max_rounds rounds after the prediction.

    The best combined plan seen is returned.  Rounds need not lower the
    potential: overlapping neighbourhoods can disagree on who yields, since
    each robot keeps only its own share of its own neighbourhood's plan.

    coupling_radius defaults to 4 d_prox: sub-problem solutions move robots
    by up to a disc diameter or so from the prediction, and with 3 d_prox
    pairs that ended up in contact had too often been planned apart (random
    7- and 10-robot instances ended 5-10 % inside each other's disc).
    """
    radius = 4.0 * problem.d_prox if coupling_radius is None else coupling_radius
    start = time.perf_counter()
    us = torch.zeros(problem.horizon, problem.n_agents, CONTROL_DIM, dtype=DTYPE)
    graph: dict[int, tuple[int, ...]] = {i: () for i in range(problem.n_agents)}
    rounds: list[DPRound] = []
    best_xs, best_us, best_potential = None, None, math.inf
    for round_index in range(max_rounds + 1):
        round_start = time.perf_counter()
        combined_us = torch.empty_like(us)
        records = []
        for agent, neighbours in graph.items():
            agents = (agent, *neighbours)
            solve_start = time.perf_counter()
            solution = ilqr(problem, agents, us[:, list(agents)], settings)
            records.append(SubproblemRecord(agent, agents, time.perf_counter() - solve_start, solution.history))
            combined_us[:, agent] = solution.us[:, 0]
        us = combined_us
        xs = problem.rollout(us)
        potential = problem.potential(xs, us).item()
        rounds.append(DPRound(round_index, potential, time.perf_counter() - round_start, graph, records))
        improvement = best_potential - potential
        if potential < best_potential:
            best_xs, best_us, best_potential = xs, us, potential
        new_graph = interaction_graph(problem, xs, radius)
        if round_index > 0 and new_graph == graph and improvement < round_tol * best_potential:
            break
        graph = new_graph
    return DPILQRResult(best_xs, best_us, best_potential, time.perf_counter() - start, rounds)


@dataclass
class TrajectoryMetrics:
    violations: int  # (pair, state) combinations with d < d_prox, each pair once
    min_distance: float  # over all pairs and states; inf for a single robot
    goal_distances: torch.Tensor  # [N] final position error
    goal_reached: torch.Tensor  # [N] bool

    @property
    def all_reached(self) -> bool:
        return bool(self.goal_reached.all())


def trajectory_metrics(problem: NavigationProblem, xs: torch.Tensor, goal_radius: float = 0.1) -> TrajectoryMetrics:
    """Safety and success of a plan xs [K+1, N, 4].

    A robot has arrived when its final position is within goal_radius
    (0.1 m, a fifth of d_prox); speed and heading are not checked.
    """
    rows, cols = torch.triu_indices(problem.n_agents, problem.n_agents, offset=1)
    distances = problem.pair_distances(xs)[:, rows, cols]
    goal_distances = torch.linalg.vector_norm(xs[-1, :, :2] - problem.goals[:, :2], dim=-1)
    return TrajectoryMetrics(
        violations=int((distances < problem.d_prox).sum()),
        min_distance=distances.min().item() if distances.numel() else math.inf,
        goal_distances=goal_distances,
        goal_reached=goal_distances < goal_radius,
    )
