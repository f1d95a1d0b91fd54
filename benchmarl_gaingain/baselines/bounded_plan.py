"""The best open-loop plan within the game's control bounds, a reference for ours.

Ours is clamped to the game's bounds (|a| <= max_acceleration, |omega| <= max_turn_rate), while
DP-iLQR, as in the authors' code, is unconstrained: on the paper game its plans leave the bounds
in about 16% of the controls. This planner asks what the bounds cost: it minimises the game
potential (the objective DP-iLQR descends; in a potential game its minimisers are Nash
equilibria) over controls within their bounds, by L-BFGS-B (scipy's box-constrained L-BFGS)
through the known dynamics, centralised and per instance. It starts from a given plan (DP-iLQR's,
clamped to the bounds), so that it finds the bounded plan nearest that local optimum.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.optimize
import torch

from benchmarl_gaingain.baselines.dp_ilqr import DTYPE, NavigationProblem


@dataclass(frozen=True)
class BoundedPlanSettings:
    max_iterations: int = 1000  # L-BFGS-B iterations
    # scipy's ftol: stop once an iteration lowers the potential by less than this, relative
    tol: float = 1e-10


@dataclass(frozen=True)
class BoundedPlanResult:
    us: torch.Tensor  # [K, N, 2], within the bounds
    potential: float
    start_potential: float  # of the start clamped to the bounds
    iterations: int
    converged: bool  # scipy's success: a tolerance was met before max_iterations
    seconds: float


def bounded_plan(
    problem: NavigationProblem,
    bounds: tuple[float, float],
    start_us: torch.Tensor,
    settings: BoundedPlanSettings = BoundedPlanSettings(),
) -> BoundedPlanResult:
    """The plan [K, N, 2] that L-BFGS-B (scipy, box constraints) reaches on the game potential
    from ``start_us`` clamped to ``bounds`` (the acceleration and turn-rate bounds), gradients
    through the known dynamics by torch."""
    shape = (problem.horizon, problem.n_agents, 2)
    if tuple(start_us.shape) != shape:
        raise ValueError(f"start_us has shape {tuple(start_us.shape)}, expected {shape} (K, N, 2)")
    if min(bounds) <= 0:
        raise ValueError(f"bounds {bounds}: expected two positive bounds (acceleration, turn rate)")
    start = time.perf_counter()
    limit = torch.tensor(bounds, dtype=DTYPE)
    start_flat = torch.maximum(torch.minimum(start_us.to(DTYPE), limit), -limit).reshape(-1).numpy()

    def potential_and_gradient(flat: np.ndarray) -> tuple[float, np.ndarray]:
        us = torch.from_numpy(flat).view(shape).requires_grad_(True)
        value = problem.potential(problem.rollout(us), us)
        (gradient,) = torch.autograd.grad(value, us)
        return value.item(), gradient.reshape(-1).numpy()

    box = np.broadcast_to(limit.numpy(), shape).reshape(-1)
    result = scipy.optimize.minimize(
        potential_and_gradient, start_flat, jac=True, method="L-BFGS-B",
        bounds=scipy.optimize.Bounds(-box, box), options={"maxiter": settings.max_iterations, "ftol": settings.tol},
    )
    return BoundedPlanResult(
        us=torch.from_numpy(result.x).view(shape).clone(),
        potential=float(result.fun),
        start_potential=potential_and_gradient(start_flat)[0],
        iterations=int(result.nit),
        converged=bool(result.success),
        seconds=time.perf_counter() - start,
    )
