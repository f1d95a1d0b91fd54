"""Tests of the distributed LQR baselines (paper ``subsec:lqr_results``)."""

import ast
import dataclasses
from pathlib import Path

import numpy as np
import pytest

import benchmarl_gaingain

from benchmarl_gaingain.baselines.lqr import solve_finite_horizon_lqr, solve_infinite_horizon_lqr
from benchmarl_gaingain.baselines.lqr_instance import LqrInstance, _mask_keeping_definiteness
from benchmarl_gaingain.baselines.zeroth_order import zeroth_order_distributed_lqr

INITIAL_BOUND = 0.1
NOISE_BOUND = 1e-3


def scalar_instance(state_costs, input_costs, b):
    horizon = len(input_costs)
    return LqrInstance(
        state_matrix=np.eye(1),
        input_matrix=np.array([[b]]),
        state_cost=np.reshape(state_costs, (horizon + 1, 1, 1)),
        input_cost=np.reshape(input_costs, (horizon, 1, 1)),
        adjacency=np.ones((horizon + 1, 1, 1)),
        noise_bound=NOISE_BOUND,
        initial_state_bound=INITIAL_BOUND,
    )


def test_riccati_matches_hand_computation_for_scalar_horizon_two():
    m0, m1, m2 = 0.5, 0.8, 0.3
    r0, r1 = 0.4, 0.9
    b = 0.7
    solution = solve_finite_horizon_lqr(scalar_instance([m0, m1, m2], [r0, r1], b))

    # Minimizing r u^2 + P' (x + b u)^2 over u gives u = -K x with K = b P' / (r + b^2 P')
    # and leaves the cost-to-go P = m + r P' / (r + b^2 P').
    p2 = m2
    k1 = b * p2 / (r1 + b**2 * p2)
    p1 = m1 + r1 * p2 / (r1 + b**2 * p2)
    k0 = b * p1 / (r0 + b**2 * p1)
    p0 = m0 + r0 * p1 / (r0 + b**2 * p1)
    initial_variance = INITIAL_BOUND**2 / 3
    noise_variance = NOISE_BOUND**2 / 3
    optimal_cost = p0 * initial_variance + (p1 + p2) * noise_variance

    np.testing.assert_allclose(solution.gains[:, 0, 0], [k0, k1], rtol=1e-12)
    np.testing.assert_allclose(solution.cost_to_go[:, 0, 0], [p0, p1, p2], rtol=1e-12)
    assert solution.expected_cost == pytest.approx(optimal_cost, rel=1e-12)


def test_expected_cost_matches_hand_computation_for_scalar_horizon_one():
    m0, m1, r0, b, gain = 0.6, 0.9, 0.3, 0.8, 0.5
    instance = scalar_instance([m0, m1], [r0], b)
    initial_variance = INITIAL_BOUND**2 / 3
    noise_variance = NOISE_BOUND**2 / 3
    # x(1) = (1 - b K) x(0) + w, so E[x(1)^2] = (1 - b K)^2 sigma_0 + sigma_w.
    expected = (m0 + r0 * gain**2) * initial_variance + m1 * (
        (1 - b * gain) ** 2 * initial_variance + noise_variance
    )
    assert instance.expected_cost(np.full((1, 1, 1), gain)) == pytest.approx(expected, rel=1e-12)


def test_long_time_invariant_horizon_first_gain_matches_discrete_are():
    n_agents, horizon = 3, 300
    rng = np.random.default_rng(3)
    input_matrix = np.diag(rng.uniform(0.5, 1.0, size=n_agents))
    reference = LqrInstance.random(n_agents=n_agents, horizon=1, graph="complete", sparse_cost=False, seed=3)
    state_cost, input_cost = reference.state_cost[0], reference.input_cost[0]
    instance = LqrInstance(
        state_matrix=np.eye(n_agents),
        input_matrix=input_matrix,
        state_cost=np.repeat(state_cost[None], horizon + 1, axis=0),
        input_cost=np.repeat(input_cost[None], horizon, axis=0),
        adjacency=np.ones((horizon + 1, n_agents, n_agents)),
        noise_bound=NOISE_BOUND,
        initial_state_bound=INITIAL_BOUND,
    )
    finite_horizon_gain = solve_finite_horizon_lqr(instance).gains[0]
    stationary_gain = solve_infinite_horizon_lqr(np.eye(n_agents), input_matrix, state_cost, input_cost)
    np.testing.assert_allclose(finite_horizon_gain, stationary_gain, rtol=0, atol=1e-6)


@pytest.mark.parametrize(
    "instance",
    [
        LqrInstance.random(seed=0),
        LqrInstance.random(n_agents=3, horizon=12, seed=1, agent_state_dim=2, agent_action_dim=1),
    ],
    ids=["paper_defaults", "two_dimensional_agents"],
)
def test_exact_expected_cost_agrees_with_monte_carlo(instance):
    gains = solve_finite_horizon_lqr(instance).gains
    for candidate in (gains, np.zeros(instance.gain_shape)):
        costs = instance.rollout_cost(candidate, 20000, np.random.default_rng(7))
        assert costs.shape == (20000,)
        standard_error = costs.std(ddof=1) / np.sqrt(costs.size)
        assert abs(costs.mean() - instance.expected_cost(candidate)) < 4 * standard_error


def test_lqr_solution_cost_is_consistent_and_optimal():
    instance = LqrInstance.random(seed=0)
    solution = solve_finite_horizon_lqr(instance)
    assert instance.expected_cost(solution.gains) == pytest.approx(solution.expected_cost, rel=1e-12)
    rng = np.random.default_rng(11)
    for scale in (1e-3, 1e-2, 1e-1):
        for _ in range(20):
            perturbed = solution.gains + scale * rng.standard_normal(instance.gain_shape)
            assert instance.expected_cost(perturbed) >= solution.expected_cost
    assert instance.expected_cost(np.zeros(instance.gain_shape)) > solution.expected_cost


def test_gain_sparsity_mask_follows_adjacency_blocks():
    instance = LqrInstance.random(n_agents=4, horizon=3, seed=2, agent_state_dim=2, agent_action_dim=3)
    for k in range(instance.horizon):
        mask = instance.gain_sparsity_mask(k)
        assert mask.shape == (4 * 3, 4 * 2)
        for i in range(4):
            for j in range(4):
                block = mask[i * 3 : (i + 1) * 3, j * 2 : (j + 1) * 2]
                assert np.all(block == bool(instance.adjacency[k, i, j]))
    np.testing.assert_array_equal(instance.gain_sparsity_masks()[1], instance.gain_sparsity_mask(1))


def test_random_instance_matches_specification():
    instance = LqrInstance.random(seed=4, sparse_cost=False)
    assert instance.gain_shape == (30, 5, 5)
    np.testing.assert_array_equal(instance.state_matrix, np.eye(5))
    b = np.diag(instance.input_matrix)
    assert np.all((b >= 0) & (b <= 1))
    np.testing.assert_array_equal(instance.input_matrix, np.diag(b))
    eigenvalues = np.concatenate(
        [np.linalg.eigvalsh(instance.state_cost).ravel(), np.linalg.eigvalsh(instance.input_cost).ravel()]
    )
    assert eigenvalues.min() >= 0.2 - 1e-12 and eigenvalues.max() <= 1.0 + 1e-12
    w = instance.adjacency
    np.testing.assert_array_equal(w, np.swapaxes(w, 1, 2))
    assert np.all(np.diagonal(w, axis1=1, axis2=2) == 1)
    assert 0 < w.mean() < 1
    assert not np.array_equal(w[0], w[1]) or not np.array_equal(w[1], w[2])


def test_masking_can_break_definiteness_and_the_shift_restores_it():
    positive_definite = 0.9 * np.ones((3, 3)) + 0.1 * np.eye(3)
    path_graph = np.array([[1, 1, 0], [1, 1, 1], [0, 1, 1]], dtype=float)
    assert np.linalg.eigvalsh(positive_definite * path_graph)[0] < 0
    repaired = _mask_keeping_definiteness(positive_definite, path_graph, 0.2)
    assert np.linalg.eigvalsh(repaired)[0] == pytest.approx(0.2)
    off_diagonal = ~np.eye(3, dtype=bool)
    np.testing.assert_array_equal(repaired[off_diagonal], (positive_definite * path_graph)[off_diagonal])


def test_sparse_cost_is_masked_and_stays_positive_definite():
    options = dict(n_agents=5, edge_probability=0.6, seed=0)
    dense = LqrInstance.random(sparse_cost=False, **options)
    sparse = LqrInstance.random(sparse_cost=True, **options)
    np.testing.assert_array_equal(dense.adjacency, sparse.adjacency)
    shifts_needed = 0
    for matrices_dense, matrices_sparse, adjacency in (
        (dense.state_cost, sparse.state_cost, sparse.adjacency),
        (dense.input_cost, sparse.input_cost, sparse.adjacency[:-1]),
    ):
        raw = matrices_dense * adjacency
        shifts = np.maximum(0.0, 0.2 - np.linalg.eigvalsh(raw)[:, 0])
        shifts_needed += int(np.count_nonzero(shifts))
        np.testing.assert_allclose(matrices_sparse, raw + shifts[:, None, None] * np.eye(5), atol=1e-15)
        assert np.all(matrices_sparse[adjacency == 0] == 0)
        assert np.linalg.eigvalsh(matrices_sparse)[:, 0].min() >= 0.2 - 1e-12
    assert shifts_needed > 0


@pytest.mark.parametrize("estimator", ["one_point", "two_point", "authors_one_point"])
def test_zeroth_order_iterates_respect_the_sparsity_pattern(estimator):
    instance = LqrInstance.random(n_agents=4, horizon=6, seed=5)
    mask = instance.gain_sparsity_masks()
    assert not mask.all()
    result = zeroth_order_distributed_lqr(
        instance,
        smoothing_radius=0.05,
        step_size=0.1 if estimator == "two_point" else 1e-3,
        iterations=50,
        rollouts_per_step=4,
        directions_per_step=2,
        estimator=estimator,
        eval_every=10,
    )
    assert not result.diverged
    assert np.all(result.gains[~mask] == 0.0)
    assert np.count_nonzero(result.gains[mask]) == mask.sum()
    np.testing.assert_array_equal(result.history_iterations, [0, 10, 20, 30, 40, 50])


def test_the_authors_estimator_moves_every_gain_the_same_way():
    # Its perturbations all have one sign, and its weights J(K + U) d / (2 r) are positive, so
    # each step raises every allowed gain: the bias behind the paper's "instability".
    instance = LqrInstance.random(n_agents=4, horizon=6, seed=5)
    mask = instance.gain_sparsity_masks()
    result = zeroth_order_distributed_lqr(
        instance, smoothing_radius=0.1, step_size=1e-4, iterations=30, estimator="authors_one_point", eval_every=10
    )
    assert np.all(result.gains[mask] > 0) and np.all(result.gains[~mask] == 0)
    two_point = zeroth_order_distributed_lqr(instance, smoothing_radius=0.05, step_size=0.1, iterations=30)
    assert np.any(two_point.gains[mask] < 0) and np.any(two_point.gains[mask] > 0)


def test_two_point_zeroth_order_reduces_cost_but_not_below_centralized_optimum():
    instance = LqrInstance.random(n_agents=3, horizon=10, seed=1)
    zero_gain_cost = instance.expected_cost(np.zeros(instance.gain_shape))
    optimum = solve_finite_horizon_lqr(instance).expected_cost
    result = zeroth_order_distributed_lqr(
        instance, smoothing_radius=0.05, step_size=0.2, iterations=400, eval_every=50, seed=0
    )
    assert not result.diverged
    assert result.history_costs[0] == pytest.approx(zero_gain_cost)
    assert result.final_cost <= 0.6 * zero_gain_cost
    assert np.all(result.history_costs >= optimum - 1e-12)
    assert result.final_cost == pytest.approx(instance.expected_cost(result.gains))


def test_zeroth_order_reports_divergence_instead_of_raising():
    instance = LqrInstance.random(n_agents=3, horizon=10, seed=1)
    result = zeroth_order_distributed_lqr(
        instance, smoothing_radius=0.05, step_size=100.0, iterations=200, eval_every=1
    )
    assert result.diverged
    assert 0 <= result.diverged_at < 200
    assert result.history_iterations[-1] == result.diverged_at
    last_cost = result.history_costs[-1]
    assert not np.isfinite(last_cost) or last_cost > 1e3 * result.history_costs[0]


@pytest.mark.parametrize(
    ("argument", "value"),
    [
        ("smoothing_radius", 0.0),
        ("smoothing_radius", -0.1),
        ("step_size", 0.0),
        ("step_size", float("nan")),
        ("iterations", -1),
        ("iterations", 2.5),
        ("rollouts_per_step", 0),
        ("directions_per_step", 0),
        ("eval_every", 0),
        ("estimator", "three_point"),
        ("divergence_factor", -1.0),
        ("initial_gains", np.zeros((2, 2, 2))),
        ("initial_gains", np.ones((10, 3, 3))),
    ],
)
def test_zeroth_order_rejects_bad_arguments(argument, value):
    instance = LqrInstance.random(n_agents=3, horizon=10, seed=1)
    arguments = dict(smoothing_radius=0.05, step_size=0.1, iterations=5)
    arguments[argument] = value
    with pytest.raises(ValueError, match=argument):
        zeroth_order_distributed_lqr(instance, **arguments)


@pytest.mark.parametrize(
    ("argument", "value"),
    [
        ("n_agents", 0),
        ("horizon", 0),
        ("graph", "ring"),
        ("edge_probability", 1.5),
        ("eigenvalue_range", (0.0, 1.0)),
        ("agent_state_dim", 0),
        ("noise_bound", -1.0),
    ],
)
def test_random_instance_rejects_bad_arguments(argument, value):
    with pytest.raises(ValueError, match=argument):
        LqrInstance.random(**{argument: value})


def test_instance_rejects_inconsistent_inputs():
    instance = LqrInstance.random(n_agents=3, horizon=4, seed=0)
    with pytest.raises(ValueError, match="n_episodes"):
        instance.rollout_cost(np.zeros(instance.gain_shape), 0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="gains"):
        instance.expected_cost(np.zeros((4, 3, 2)))
    with pytest.raises(ValueError, match="k must"):
        instance.gain_sparsity_mask(4)
    asymmetric = instance.adjacency.copy()
    asymmetric[0, 0, 1], asymmetric[0, 1, 0] = 1.0, 0.0
    with pytest.raises(ValueError, match="adjacency"):
        dataclasses.replace(instance, adjacency=asymmetric)
    indefinite = instance.input_cost.copy()
    indefinite[2] = -np.eye(3)
    with pytest.raises(ValueError, match="input_cost"):
        dataclasses.replace(instance, input_cost=indefinite)


def test_baselines_are_numpy_code():
    # Importing the package registers it in BenchMARL (so torch comes along); the baselines'
    # own code must still use only numpy and scipy, so they run wherever those do.
    heavy = {"torch", "benchmarl", "torchrl", "vmas", "tensordict"}
    for name in ("lqr", "zeroth_order", "lqr_instance", "constrained_lqr"):
        tree = ast.parse((Path(benchmarl_gaingain.__file__).parent / "baselines" / f"{name}.py").read_text())
        imported = {alias.name.split(".")[0] for node in ast.walk(tree) if isinstance(node, ast.Import) for alias in node.names}
        imported |= {node.module.split(".")[0] for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and node.module}
        assert not heavy & imported, (name, heavy & imported)
