"""Centralized LQR baselines for the distributed regulation game.

The finite-horizon solution is the ``LQR`` reference of the paper's Section
``subsec:lqr_results``: with full state information and known model, the
optimal policy is the time-varying linear feedback ``u(k) = -K*(k) x(k)``
given by the backward Riccati recursion (it ignores the communication graph,
so it lower-bounds every graph-constrained method such as the zeroth-order
method of Furieri, Zheng and Kamgarpour, L4DC 2020). Because the process noise
is zero-mean and independent of the state, certainty equivalence holds and the
noise only adds ``sum_k tr(P(k+1) Sigma_w)`` to the optimal expected cost.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.linalg

from benchmarl_gaingain.baselines.lqr_instance import LqrInstance


@dataclasses.dataclass(frozen=True, eq=False)
class LqrSolution:
    """Optimal finite-horizon policy.

    Attributes:
        gains: ``K*(k)`` for ``k = 0..K-1``, shape ``[K, N n_u, N n_x]``.
        cost_to_go: ``P(k)`` for ``k = 0..K`` (``P(K) = M(K)``), shape ``[K + 1, N n_x, N n_x]``.
        expected_cost: ``tr(P(0) Sigma_0) + sum_{k=0}^{K-1} tr(P(k+1) Sigma_w)``.
    """

    gains: np.ndarray
    cost_to_go: np.ndarray
    expected_cost: float


def _optimal_gain(
    state_matrix: np.ndarray, input_matrix: np.ndarray, input_cost: np.ndarray, cost_to_go: np.ndarray
) -> np.ndarray:
    input_times_cost = input_matrix.T @ cost_to_go
    return scipy.linalg.solve(
        input_cost + input_times_cost @ input_matrix, input_times_cost @ state_matrix, assume_a="pos"
    )


def solve_finite_horizon_lqr(instance: LqrInstance) -> LqrSolution:
    """Backward Riccati recursion for time-varying ``M(k)``, ``R(k)``.

    ``K(k) = (R(k) + B^T P(k+1) B)^{-1} B^T P(k+1) A`` and ``P(k)`` is updated in
    the Joseph form ``M(k) + K^T R K + (A - B K)^T P(k+1) (A - B K)``, which
    stays symmetric positive semidefinite under rounding.
    """
    a, b = instance.state_matrix, instance.input_matrix
    horizon = instance.horizon
    gains = np.empty(instance.gain_shape)
    cost_to_go = np.empty((horizon + 1, instance.state_dim, instance.state_dim))
    cost_to_go[horizon] = instance.state_cost[horizon]
    for k in range(horizon - 1, -1, -1):
        next_cost_to_go = cost_to_go[k + 1]
        gain = _optimal_gain(a, b, instance.input_cost[k], next_cost_to_go)
        closed_loop = a - b @ gain
        current = instance.state_cost[k] + gain.T @ instance.input_cost[k] @ gain
        current = current + closed_loop.T @ next_cost_to_go @ closed_loop
        cost_to_go[k] = 0.5 * (current + current.T)
        gains[k] = gain
    expected_cost = float(np.sum(cost_to_go[0] * instance.initial_state_covariance))
    expected_cost += float(np.sum(cost_to_go[1:] * instance.noise_covariance))
    for array in (gains, cost_to_go):
        array.setflags(write=False)
    return LqrSolution(gains=gains, cost_to_go=cost_to_go, expected_cost=expected_cost)


def solve_infinite_horizon_lqr(
    state_matrix: np.ndarray, input_matrix: np.ndarray, state_cost: np.ndarray, input_cost: np.ndarray
) -> np.ndarray:
    """Stationary gain ``K = (R + B^T P B)^{-1} B^T P A`` from the discrete algebraic Riccati equation."""
    a = np.asarray(state_matrix, dtype=float)
    b = np.asarray(input_matrix, dtype=float)
    q = np.asarray(state_cost, dtype=float)
    r = np.asarray(input_cost, dtype=float)
    cost_to_go = scipy.linalg.solve_discrete_are(a, b, q, r)
    return _optimal_gain(a, b, r, cost_to_go)
