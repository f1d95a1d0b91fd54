"""Exact optima of the LQR game over structured classes of linear gains.

The reference lines of the paper's Section ``subsec:lqr_results``: a learned linear policy of a
given class can at best reach the lowest expected cost of that class, so a learning curve is
judged against the optimum of its own class, not only against the unconstrained LQR. (A
nonlinear policy such as ours is not confined to a linear class; for it the line is a
reference, not a bound.)

A *policy class* is a set of gain sequences ``K(0..K-1)`` with ``u(k) = -K(k) x(k)``:

- ``time_varying_masked``: any ``K(k)`` with the sparsity of the known graph W(k) (the class of
  the zeroth-order method of Furieri et al.);
- ``time_varying_diagonal``: ``K(k)`` block diagonal, each agent uses only its own state;
- ``time_invariant_masked``: one matrix ``G`` used as ``K(k) = G (.) mask(W(k))`` at every step,
  the linear part of a time-invariant policy that sees its graph neighbours (ours without the
  time step);
- ``time_invariant_full``: one matrix ``G`` at every step, no graph constraint;
- ``time_invariant_diagonal``: one block-diagonal ``G``, each agent uses only its own state;
- ``time_invariant_tied``: agent i applies one gain block ``g_i`` to its own state and to every
  neighbour's, ``K(k)[i, j] = g_i`` where W(k) links i and j. Not a design anyone would choose:
  it is where ours with a last attention layer one feature wide is held (its tanh-bounded scalar
  logits keep the own token's gain apart from its neighbours' only partly; ``results/lqr/README.md``).

The expected cost of a linear gain sequence is exact (``LqrInstance.expected_cost``), and so is
its gradient: with the closed loop ``A_k = A - B K(k)``, the second moments
``Sigma(k+1) = A_k Sigma(k) A_k^T + Sigma_w`` and the cost-to-go
``P(k) = M(k) + K(k)^T R(k) K(k) + A_k^T P(k+1) A_k`` (``P(K) = M(K)``),

    dJ / dK(k) = 2 (R(k) K(k) - B^T P(k+1) A_k) Sigma(k).

A stochastic linear policy ``u = -K(k) x + e``, ``e ~ N(0, s^2 I)`` (a policy-gradient learner's
exploration, ``action_noise_std=s``), is exact the same way: the noise enters the state through
B, adding ``s^2 B B^T`` to ``Sigma_w``, and costs ``s^2 tr R(k)`` per step whatever the gains.
Its class optimum is what a learner that explores at s converges to, scored with the noise.

The class optimum is found by L-BFGS on the class's free parameters from the zero gain; with
the mask all ones and time-varying gains it is the Riccati solution, which the tests check. The
masked classes are not convex in general, so the result is a local optimum: a reference that a
learner of that class should reach, not a proven lower bound.
"""

from __future__ import annotations

import dataclasses
from typing import Literal, Tuple

import numpy as np
import scipy.optimize

from benchmarl_gaingain.baselines.lqr_instance import LqrInstance

PolicyClass = Literal[
    "time_varying_masked", "time_varying_diagonal", "time_invariant_masked", "time_invariant_full",
    "time_invariant_diagonal", "time_invariant_tied",
]
POLICY_CLASSES: Tuple[str, ...] = (
    "time_varying_masked",
    "time_varying_diagonal",
    "time_invariant_masked",
    "time_invariant_full",
    "time_invariant_diagonal",
    "time_invariant_tied",
)


def expected_cost_and_gradient(
    instance: LqrInstance, gains: np.ndarray, action_noise_std: float = 0.0
) -> Tuple[float, np.ndarray]:
    """Exact expected cost of ``gains`` ``[K, N n_u, N n_x]`` and its gradient, same shape, with
    N(0, action_noise_std^2) noise added to every action (see the module docstring)."""
    gains = np.asarray(gains, dtype=float)
    if gains.shape != instance.gain_shape:
        raise ValueError(f"gains must have shape {instance.gain_shape}, got {gains.shape}")
    if not (np.isfinite(action_noise_std) and action_noise_std >= 0):
        raise ValueError(f"action_noise_std must be finite and non-negative, got {action_noise_std!r}")
    a, b = instance.state_matrix, instance.input_matrix
    noise_covariance = instance.noise_covariance + action_noise_std**2 * b @ b.T
    horizon = instance.horizon
    closed_loops = a - b @ gains  # [K, n_x, n_x]
    second_moments = np.empty((horizon + 1, instance.state_dim, instance.state_dim))
    second_moments[0] = instance.initial_state_covariance
    for k in range(horizon):
        second_moments[k + 1] = closed_loops[k] @ second_moments[k] @ closed_loops[k].T + noise_covariance
    cost_to_go = instance.state_cost[horizon]
    cost = float(np.sum(cost_to_go * second_moments[horizon]))
    cost += action_noise_std**2 * float(np.trace(instance.input_cost, axis1=1, axis2=2).sum())
    gradient = np.empty_like(gains)
    for k in range(horizon - 1, -1, -1):
        input_weighted = instance.input_cost[k] @ gains[k]
        gradient[k] = 2.0 * (input_weighted - b.T @ cost_to_go @ closed_loops[k]) @ second_moments[k]
        stage_weight = instance.state_cost[k] + gains[k].T @ input_weighted
        cost += float(np.sum(stage_weight * second_moments[k]))
        cost_to_go = stage_weight + closed_loops[k].T @ cost_to_go @ closed_loops[k]
    return cost, gradient


def class_masks(instance: LqrInstance, policy_class: PolicyClass) -> np.ndarray:
    """Which entries of each ``K(k)`` the class may use, ``[K, N n_u, N n_x]`` bool."""
    if policy_class in ("time_varying_masked", "time_invariant_masked", "time_invariant_tied"):
        return instance.gain_sparsity_masks()
    if policy_class in ("time_varying_diagonal", "time_invariant_diagonal"):
        block = np.ones((instance.agent_action_dim, instance.agent_state_dim), dtype=bool)
        own = np.kron(np.eye(instance.n_agents, dtype=bool), block)
        return np.broadcast_to(own, instance.gain_shape).copy()
    if policy_class == "time_invariant_full":
        return np.ones(instance.gain_shape, dtype=bool)
    raise ValueError(f"policy_class must be one of {POLICY_CLASSES}, got {policy_class!r}")


def is_time_invariant(policy_class: PolicyClass) -> bool:
    return policy_class.startswith("time_invariant")


@dataclasses.dataclass(frozen=True, eq=False)
class ClassOptimum:
    """Attributes:
    gains: the optimal gain sequence, ``instance.gain_shape`` (masked, repeated if time-invariant).
    expected_cost: its exact expected cost, with the action noise it was optimised under.
    iterations: L-BFGS iterations used.
    gradient_norm: the largest entry of the projected gradient at the optimum.
    converged, message: what L-BFGS said; a line search that met a destabilising trial (an
        infinite cost) can stop it early, which this records instead of hiding.
    """

    policy_class: str
    gains: np.ndarray
    expected_cost: float
    iterations: int
    gradient_norm: float
    converged: bool
    message: str


def class_optimum(
    instance: LqrInstance, policy_class: PolicyClass, tolerance: float = 1e-15, max_iterations: int = 20_000,
    action_noise_std: float = 0.0,
) -> ClassOptimum:
    """The lowest expected cost of ``policy_class`` on ``instance`` (a local optimum, see above),
    with ``action_noise_std`` exploration noise on the actions; ``expected_cost`` is then the
    cost with that noise."""
    masks = class_masks(instance, policy_class)
    # The free parameters and how they make the gain sequence: ``reduce`` maps a gradient with
    # respect to the gains back onto the parameters (the adjoint of ``expand``).
    if policy_class == "time_invariant_tied":
        block_shape = (instance.action_dim, instance.agent_state_dim)  # g_i stacked over i
        expand = lambda p: np.tile(p, (1, instance.n_agents))  # noqa: E731
        reduce = lambda g: g.sum(0).reshape(instance.action_dim, instance.n_agents, -1).sum(1)  # noqa: E731
    elif is_time_invariant(policy_class):
        block_shape = instance.gain_shape[1:]
        expand, reduce = (lambda p: p), (lambda g: g.sum(0))
    else:
        block_shape = instance.gain_shape
        expand, reduce = (lambda p: p), (lambda g: g)

    def gains_of(parameters: np.ndarray) -> np.ndarray:
        return masks * expand(parameters.reshape(block_shape))

    def objective(parameters: np.ndarray) -> Tuple[float, np.ndarray]:
        cost, gradient = expected_cost_and_gradient(instance, gains_of(parameters), action_noise_std)
        return cost, reduce(gradient * masks).ravel()

    start = np.zeros(int(np.prod(block_shape)))
    with np.errstate(over="ignore", invalid="ignore"):
        result = scipy.optimize.minimize(
            objective, start, jac=True, method="L-BFGS-B",
            options=dict(maxiter=max_iterations, ftol=tolerance, gtol=1e-10, maxcor=30),
        )
    gains = gains_of(result.x)
    gains.setflags(write=False)
    return ClassOptimum(
        policy_class=policy_class,
        gains=gains,
        expected_cost=expected_cost_and_gradient(instance, gains, action_noise_std)[0],
        iterations=int(result.nit),
        gradient_norm=float(np.abs(result.jac).max()),
        converged=bool(result.success),
        message=str(result.message),
    )
