"""Model-free zeroth-order learning of a distributed LQ regulator.

Baseline of the paper's Section ``subsec:lqr_results``: the method of Furieri,
Zheng and Kamgarpour, "Learning the globally optimal distributed LQ regulator"
(L4DC 2020). It learns a time-varying gain sequence ``K(0..K-1)`` constrained to
the communication pattern (``LqrInstance.gain_sparsity_mask``) using only
sampled episode costs. Each iteration draws ``directions_per_step`` directions
``U`` uniformly on the sphere of radius ``r`` inside the pattern subspace of
dimension ``d`` and estimates the gradient of the smoothed cost from
``rollouts_per_step`` episodes per direction:

* one point (the estimator of Furieri et al.): ``(d / r^2) J(K + U) U``;
* two point: ``(d / (2 r^2)) (J(K + U) - J(K - U)) U``, with both costs taken
  on the same sampled episodes so that the episode noise cancels in the
  difference;
* ``authors_one_point``: the estimator of the paper's code
  (``experiments/iv_a_lqr/case_1_linear_system.py``), kept to reproduce its
  "instability": ``U`` is ``torch.rand`` (every entry >= 0; <= 0 in our sign
  convention, see ``_sample_authors_directions``) normalised to a norm uniform in
  ``[0, r]``, and the estimate is ``(d / (2 r)) J(K + U) U``. Its
  directions do not average to zero, so the estimate is biased by
  ``(d / (2 r)) J(K) E[U]``: every gain entry drifts the same way, in proportion
  to the cost, until the closed loop is unstable.

The step ``K <- K - step_size * grad`` is projected back onto the pattern.
The exact expected cost is only used for monitoring, never for learning.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import numpy as np

from benchmarl_gaingain.baselines.lqr_instance import LqrInstance

Estimator = Literal["one_point", "two_point", "authors_one_point"]
_ESTIMATORS = ("one_point", "two_point", "authors_one_point")


@dataclasses.dataclass(frozen=True, eq=False)
class ZerothOrderResult:
    """Outcome of a zeroth-order run.

    Attributes:
        gains: the iterate when learning stopped, shape ``instance.gain_shape``.
        history_iterations: number of updates applied at each evaluation.
        history_costs: exact expected cost at those iterations (the last one
            may be non-finite or above the bound when the run diverged).
        diverged_at: number of updates after which the iterate was found
            unstable, or ``None`` if the run completed.
    """

    gains: np.ndarray
    history_iterations: np.ndarray
    history_costs: np.ndarray
    diverged_at: int | None

    @property
    def diverged(self) -> bool:
        return self.diverged_at is not None

    @property
    def final_cost(self) -> float:
        return float(self.history_costs[-1])


def _require_positive_number(name: str, value: float) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    if not np.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")


def _require_int_at_least(name: str, value: int, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")


def _sample_directions(
    mask: np.ndarray, n_directions: int, radius: float, rng: np.random.Generator
) -> np.ndarray:
    """Uniform samples on the radius-``radius`` sphere of the subspace of gains supported on ``mask``."""
    directions = rng.standard_normal((n_directions, *mask.shape)) * mask
    norms = np.sqrt(np.sum(directions**2, axis=(1, 2, 3), keepdims=True))
    return radius * directions / norms


def _sample_authors_directions(
    mask: np.ndarray, n_directions: int, radius: float, rng: np.random.Generator
) -> np.ndarray:
    """The paper code's perturbations: entries uniform in [0, 1) on the pattern, rescaled to a
    norm uniform in [0, radius). That code acts with u = +G x and we with u = -K x, so its
    all-positive perturbation of G is an all-negative one of K."""
    directions = -rng.random((n_directions, *mask.shape)) * mask
    norms = np.sqrt(np.sum(directions**2, axis=(1, 2, 3), keepdims=True))
    return radius * rng.random((n_directions, 1, 1, 1)) * directions / norms


def zeroth_order_distributed_lqr(
    instance: LqrInstance,
    *,
    smoothing_radius: float,
    step_size: float,
    iterations: int,
    rollouts_per_step: int = 1,
    directions_per_step: int = 1,
    estimator: Estimator = "two_point",
    eval_every: int = 100,
    seed: int = 0,
    initial_gains: np.ndarray | None = None,
    divergence_factor: float = 1e3,
) -> ZerothOrderResult:
    """Run the zeroth-order method of Furieri et al. on ``instance``.

    Args:
        smoothing_radius: ``r``, norm of the perturbation over all time steps.
        step_size: gradient step.
        iterations: number of gradient updates.
        rollouts_per_step: sampled episodes averaged per direction (and sign).
        directions_per_step: directions averaged into one gradient estimate.
        estimator: ``"one_point"``, ``"two_point"`` or ``"authors_one_point"``.
        eval_every: period, in updates, of the exact-cost evaluations (the
            initial and final iterates are always evaluated).
        seed: seed of the generator for directions and episodes.
        initial_gains: starting point, zero outside the pattern; zeros by default.
        divergence_factor: the run stops as diverged once a sampled or exact
            cost is non-finite or exceeds this factor times the exact cost of
            the initial gains.
    """
    _require_positive_number("smoothing_radius", smoothing_radius)
    _require_positive_number("step_size", step_size)
    _require_int_at_least("iterations", iterations, 0)
    _require_int_at_least("rollouts_per_step", rollouts_per_step, 1)
    _require_int_at_least("directions_per_step", directions_per_step, 1)
    _require_int_at_least("eval_every", eval_every, 1)
    _require_positive_number("divergence_factor", divergence_factor)
    if estimator not in _ESTIMATORS:
        raise ValueError(f"estimator must be one of {_ESTIMATORS}, got {estimator!r}")

    mask = instance.gain_sparsity_masks()
    if initial_gains is None:
        gains = np.zeros(instance.gain_shape)
    else:
        gains = np.array(initial_gains, dtype=float)
        if gains.shape != instance.gain_shape:
            raise ValueError(f"initial_gains must have shape {instance.gain_shape}, got {gains.shape}")
        if np.any(gains[~mask] != 0):
            raise ValueError("initial_gains must be zero outside the gain sparsity pattern")

    initial_cost = instance.expected_cost(gains)
    if not np.isfinite(initial_cost):
        raise ValueError(f"initial_gains must have a finite expected cost, got {initial_cost!r}")
    cost_bound = divergence_factor * initial_cost
    n_parameters = int(mask.sum())
    rng = np.random.default_rng(seed)

    def is_unstable(costs: np.ndarray | float) -> bool:
        return bool(np.any(~np.isfinite(costs)) or np.any(np.asarray(costs) > cost_bound))

    history_iterations = [0]
    history_costs = [initial_cost]
    diverged_at = None
    with np.errstate(over="ignore", invalid="ignore"):
        for iteration in range(iterations):
            sample = _sample_authors_directions if estimator == "authors_one_point" else _sample_directions
            directions = sample(mask, directions_per_step, smoothing_radius, rng)
            initial_states, disturbances = instance.sample_episode_randomness(
                (directions_per_step, rollouts_per_step), rng
            )
            # Gains get an episode axis so they broadcast over each direction's episodes.
            perturbed_plus = (gains + directions)[:, None]
            cost_plus = instance.simulate_cost(perturbed_plus, initial_states, disturbances).mean(axis=1)
            if estimator == "two_point":
                perturbed_minus = (gains - directions)[:, None]
                cost_minus = instance.simulate_cost(
                    perturbed_minus, initial_states, disturbances
                ).mean(axis=1)
                sampled_costs = np.concatenate([cost_plus, cost_minus])
                weights = (cost_plus - cost_minus) * n_parameters / (2.0 * smoothing_radius**2)
            elif estimator == "one_point":
                sampled_costs = cost_plus
                weights = cost_plus * n_parameters / smoothing_radius**2
            else:
                sampled_costs = cost_plus
                weights = cost_plus * n_parameters / (2.0 * smoothing_radius)
            if is_unstable(sampled_costs):
                diverged_at = iteration
                break

            gradient = np.tensordot(weights, directions, axes=1) / directions_per_step
            gains = np.where(mask, gains - step_size * gradient, 0.0)

            completed = iteration + 1
            if completed % eval_every == 0 or completed == iterations:
                cost = instance.expected_cost(gains)
                history_iterations.append(completed)
                history_costs.append(cost)
                if is_unstable(cost):
                    diverged_at = completed
                    break

    if diverged_at is not None and history_iterations[-1] != diverged_at:
        history_iterations.append(diverged_at)
        history_costs.append(instance.expected_cost(gains))
    gains.setflags(write=False)
    return ZerothOrderResult(
        gains=gains,
        history_iterations=np.asarray(history_iterations),
        history_costs=np.asarray(history_costs),
        diverged_at=diverged_at,
    )
