import math

import numpy as np
import pytest
import torch

from benchmarl_gaingain.baselines.dp_ilqr import (
    DTYPE,
    ILQRSettings,
    NavigationProblem,
    dp_ilqr,
    ilqr,
    paper_instance,
    PAPER_MIN_SEPARATION,
    random_instance,
    trajectory_metrics,
    unicycle_jacobians,
    unicycle_step,
)

# The proximity cost is a soft quadratic hinge with zero slope at d_prox, so an
# optimal plan always grazes the disc by a little (about 1/beta); with the stiff
# hinge below this is the penetration we accept as "no violation".
STIFF_BETA = 1.0e4
PENETRATION_TOLERANCE = 0.01


def _random_trajectory(problem: NavigationProblem, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    us = torch.randn(problem.horizon, problem.n_agents, 2, dtype=DTYPE, generator=generator)
    return problem.rollout(us), us


@pytest.fixture
def crowded_problem() -> NavigationProblem:
    """Four robots squeezed together so that several pairs are inside each other's disc."""
    spread_out, _ = random_instance(4, seed=3)
    squeeze_positions = torch.tensor([0.15, 0.15, 1.0, 1.0], dtype=DTYPE)
    problem = NavigationProblem(spread_out.x0 * squeeze_positions, spread_out.goals, horizon=6)
    xs, _ = _random_trajectory(problem, seed=0)
    rows, cols = torch.triu_indices(4, 4, offset=1)
    assert (problem.pair_distances(xs)[:, rows, cols] < problem.d_prox).sum() >= 10
    return problem


def _central_differences(function, point: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    directions = eps * torch.eye(point.numel(), dtype=DTYPE)
    return torch.stack([(function(point + e) - function(point - e)) / (2 * eps) for e in directions], dim=1)


def test_linearization_matches_finite_differences(crowded_problem):
    problem = crowded_problem
    xs, us = _random_trajectory(problem, seed=1)
    A, B = problem.linearize(xs, us)

    def joint_step(x_flat, u_flat):
        return unicycle_step(x_flat.view(-1, 4), u_flat.view(-1, 2), problem.dt).reshape(-1)

    # k = 0 starts at rest; later steps exercise the speed-dependent entries.
    for k in (0, 3, 5):
        x, u = xs[k].reshape(-1), us[k].reshape(-1)
        torch.testing.assert_close(A[k], _central_differences(lambda x_: joint_step(x_, u), x), atol=1e-8, rtol=0)
        torch.testing.assert_close(B[k], _central_differences(lambda u_: joint_step(x, u_), u), atol=1e-8, rtol=0)


def test_quadratization_is_gradient_and_gauss_newton_hessian(crowded_problem):
    problem = crowded_problem
    xs, us = _random_trajectory(problem, seed=2)
    l_x, l_u, l_xx, l_uu = problem.quadratize(xs, us)
    rows, cols = torch.triu_indices(problem.n_agents, problem.n_agents, offset=1)

    def potential_by_pairs(x_flat, u_flat):
        x = x_flat.view(xs.shape)
        distances = torch.linalg.vector_norm(x[:, rows, :2] - x[:, cols, :2], dim=-1)
        pair = problem.beta * torch.clamp(problem.d_prox - distances, min=0).square().sum()
        return problem.goal_costs(x, u_flat.view(us.shape)).sum() + pair

    grad_x, grad_u = torch.autograd.functional.jacobian(potential_by_pairs, (xs.reshape(-1), us.reshape(-1)))
    torch.testing.assert_close(l_x, grad_x.view(l_x.shape))
    torch.testing.assert_close(l_u, grad_u.view(l_u.shape))

    # Gauss-Newton: goal Hessian plus 2 beta J_r^T J_r for the active pair residuals r = d - d_prox.
    def pair_residuals(x_flat):
        x = x_flat.view(xs.shape)
        distances = torch.linalg.vector_norm(x[:, rows, :2] - x[:, cols, :2], dim=-1)
        return torch.clamp(distances - problem.d_prox, max=0)

    residual_jacobian = torch.autograd.functional.jacobian(pair_residuals, xs.reshape(-1)).flatten(0, 1)
    goal_hessian = torch.autograd.functional.hessian(
        lambda x_flat: problem.goal_costs(x_flat.view(xs.shape), us).sum(), xs.reshape(-1)
    )
    expected = goal_hessian + 2 * problem.beta * residual_jacobian.T @ residual_jacobian
    n_x = l_x.shape[1]
    for k in range(xs.shape[0]):
        block = slice(k * n_x, (k + 1) * n_x)
        torch.testing.assert_close(l_xx[k], expected[block, block])
    torch.testing.assert_close(l_uu, 2 * torch.eye(us[0].numel(), dtype=DTYPE))


def test_potential_counts_each_pair_once(crowded_problem):
    problem = crowded_problem
    xs, us = _random_trajectory(problem, seed=3)
    pair_total = problem.agent_costs(xs, us).sum() - problem.goal_costs(xs, us).sum()
    assert pair_total > 0
    torch.testing.assert_close(problem.potential(xs, us), problem.goal_costs(xs, us).sum() + pair_total / 2)


def test_cost_terms_of_robots_standing_still_have_their_closed_forms():
    """Two robots at rest 0.3 apart (inside d_prox = 0.5), each 1 m east of its goal, no control:
    each pays e'Me at steps k < K, e'M_K e at K, no effort, and beta (d_prox - 0.3)^2 at each of
    the K + 1 states; the terms add up to J_i."""
    x0 = torch.tensor([[0.0, 0.0, 0.0, 0.0], [0.0, 0.3, 0.0, 0.0]], dtype=DTYPE)
    goals = x0 - torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=DTYPE)
    problem = NavigationProblem(x0, goals, horizon=3)
    us = torch.zeros(3, 2, 2, dtype=DTYPE)
    xs = problem.rollout(us)
    terms = problem.cost_terms(xs, us)
    ones = torch.ones(2, dtype=DTYPE)
    torch.testing.assert_close(terms["running"], 3 * problem.M[0, 0] * ones)
    torch.testing.assert_close(terms["terminal"], problem.M_terminal[0, 0] * ones)
    torch.testing.assert_close(terms["effort"], 0 * ones)
    torch.testing.assert_close(terms["pair"], 4 * problem.beta * (problem.d_prox - 0.3) ** 2 * ones)
    torch.testing.assert_close(problem.agent_costs(xs, us), sum(terms.values()))


@pytest.mark.parametrize("n_agents", [2, 7, 20])
def test_random_instance_keeps_starts_and_goals_apart(n_agents):
    problem, side = random_instance(n_agents, seed=5)
    assert side == pytest.approx(2.0 * math.ceil(math.sqrt(n_agents)))
    for points in (problem.x0, problem.goals):
        assert points[:, :2].abs().max() <= side / 2
        distances = torch.pdist(points[:, :2])
        assert distances.min() >= problem.d_prox


@pytest.mark.parametrize("n_agents", [2, 7, 15])
def test_paper_instance_is_uniform_in_a_square_of_side_n_with_starts_apart(n_agents):
    problem, side = paper_instance(n_agents, seed=5)
    assert side == n_agents
    for points in (problem.x0, problem.goals):
        assert points[:, :2].abs().max() <= side / 2
        assert torch.pdist(points[:, :2]).min() >= PAPER_MIN_SEPARATION
        assert not points[:, 2:].any(), "at rest, heading 0"
    assert torch.equal(problem.M, torch.eye(4, dtype=DTYPE)) and torch.equal(problem.M_terminal, 100 * problem.M)
    again, _ = paper_instance(n_agents, seed=5)
    other, _ = paper_instance(n_agents, seed=6)
    assert torch.equal(again.x0, problem.x0) and not torch.equal(other.x0, problem.x0)


def test_paper_instance_spreads_over_the_whole_square():
    # Uniform in the square: the starts' mean is near the centre and they reach its corners.
    starts = torch.cat([paper_instance(7, seed)[0].x0[:, :2] for seed in range(200)])
    assert starts.mean(0).abs().max() < 0.2
    for corner in ([-3.5, -3.5], [-3.5, 3.5], [3.5, -3.5], [3.5, 3.5]):
        assert torch.linalg.vector_norm(starts - torch.tensor(corner, dtype=DTYPE), dim=-1).min() < 0.3


def test_paper_instance_refuses_a_separation_that_does_not_fit():
    # Two points of a 3 m square are at most 4.24 m apart.
    with pytest.raises(ValueError, match="3 points 5.0 m apart do not fit in a square of side 3.0 m"):
        paper_instance(3, seed=0, min_separation=5.0)


def test_single_robot_reaches_goal_with_monotone_cost():
    # Starting sideways to the goal makes the problem genuinely nonlinear.
    problem = NavigationProblem(
        x0=torch.tensor([[0.0, 0.0, 0.0, math.pi / 2]], dtype=DTYPE),
        goals=torch.tensor([[2.0, 1.0, 0.0, 0.0]], dtype=DTYPE),
    )
    result = ilqr(problem)
    accepted_costs = [record.cost for record in result.history if record.accepted]
    assert result.converged
    assert len(accepted_costs) >= 3
    assert all(later < earlier for earlier, later in zip(accepted_costs, accepted_costs[1:]))
    metrics = trajectory_metrics(problem, result.xs)
    assert metrics.goal_distances.item() < 0.1
    assert metrics.violations == 0 and metrics.min_distance == math.inf


def test_failed_line_search_raises_mu_and_retries():
    # A single overshooting step size fails until mu has shrunk the step.
    problem = NavigationProblem(
        x0=torch.tensor([[0.0, 0.0, 0.0, math.pi / 2]], dtype=DTYPE),
        goals=torch.tensor([[2.0, 1.0, 0.0, 0.0]], dtype=DTYPE),
    )
    settings = ILQRSettings(alphas=(4.0,), max_iterations=12)
    history = ilqr(problem, settings=settings).history
    assert len(history) == settings.max_iterations
    assert not history[0].accepted
    for record, following in zip(history, history[1:]):
        factor = settings.mu_decrease if record.accepted else settings.mu_increase
        assert following.mu == pytest.approx(record.mu * factor)
    assert any(record.accepted for record in history)
    assert history[-1].cost < history[0].cost


def test_centralized_head_on_swap_avoids_collision():
    # An exactly collinear swap is a saddle: the pair gradient has no lateral
    # component, so the robots are offset by 0.1 m in opposite directions.
    offset = 0.1
    problem = NavigationProblem(
        x0=torch.tensor([[-2.0, -offset, 0.0, 0.0], [2.0, offset, 0.0, math.pi]], dtype=DTYPE),
        goals=torch.tensor([[2.0, -offset, 0.0, 0.0], [-2.0, offset, 0.0, math.pi]], dtype=DTYPE),
        beta=STIFF_BETA,
    )
    result = ilqr(problem)
    metrics = trajectory_metrics(problem, result.xs)
    assert result.converged
    assert metrics.min_distance >= problem.d_prox - PENETRATION_TOLERANCE
    assert metrics.all_reached


@pytest.mark.parametrize(
    "beta, penetration_tolerance",
    # The default hinge (the public DP-iLQR code's weight) lets plans graze deeper.
    [(STIFF_BETA, PENETRATION_TOLERANCE), (NavigationProblem.beta, 0.1)],
)
def test_dp_ilqr_matches_centralized_on_seven_robots(beta, penetration_tolerance):
    problem, _ = random_instance(7, seed=0, beta=beta)
    centralized = ilqr(problem)
    max_rounds = 4
    distributed = dp_ilqr(problem, max_rounds=max_rounds)
    metrics = trajectory_metrics(problem, distributed.xs)

    final_round = distributed.rounds[-1]
    # Settled (graph fixed, potential flat) before running out of rounds.
    assert 2 <= len(distributed.rounds) <= max_rounds
    assert any(final_round.graph.values())
    assert min(len(s.agents) for s in final_round.subproblems) < problem.n_agents
    assert distributed.potential <= 1.01 * centralized.cost
    assert metrics.min_distance >= problem.d_prox - penetration_tolerance
    assert metrics.all_reached


def test_unicycle_jacobians_are_those_of_the_unicycle_step():
    generator = torch.Generator().manual_seed(0)
    for _ in range(5):
        x = torch.randn(4, generator=generator, dtype=torch.float64)
        u = torch.randn(2, generator=generator, dtype=torch.float64)
        A, B = torch.autograd.functional.jacobian(lambda x, u: unicycle_step(x, u, 0.05), (x, u))
        A_derived, B_derived = unicycle_jacobians(x, 0.05)
        np.testing.assert_allclose(A_derived.numpy(), A.numpy(), rtol=0, atol=1e-15)
        np.testing.assert_allclose(B_derived.numpy(), B.numpy(), rtol=0, atol=1e-15)
