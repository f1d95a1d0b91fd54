"""Exact optima over classes of linear gains (``baselines/constrained_lqr.py``), the
model-based proximity oracle and the authors' REINFORCE loss (``experiments/lqr_model_based.py``)."""

import numpy as np
import pytest
import torch

from benchmarl_gaingain.baselines.constrained_lqr import (
    POLICY_CLASSES,
    class_masks,
    class_optimum,
    expected_cost_and_gradient,
)
from benchmarl_gaingain.baselines.lqr import solve_finite_horizon_lqr
from benchmarl_gaingain.baselines.lqr_instance import LqrInstance
from benchmarl_gaingain.experiments import lqr_model_based as model_based
from benchmarl_gaingain.tasks.lqr_game import GameModel


@pytest.fixture(scope="module")
def instance():
    return LqrInstance.random(n_agents=4, horizon=6, seed=3, agent_state_dim=2, agent_action_dim=1)


def test_gradient_matches_central_differences(instance):
    rng = np.random.default_rng(0)
    gains = 0.3 * rng.standard_normal(instance.gain_shape)
    cost, gradient = expected_cost_and_gradient(instance, gains)
    assert cost == pytest.approx(instance.expected_cost(gains), rel=1e-12)
    for _ in range(5):
        direction = rng.standard_normal(instance.gain_shape)
        step = 1e-6
        numeric = (instance.expected_cost(gains + step * direction) - instance.expected_cost(gains - step * direction)) / (2 * step)
        assert np.sum(gradient * direction) == pytest.approx(numeric, rel=1e-6, abs=1e-10)


def test_with_the_mask_all_ones_the_time_varying_optimum_is_the_riccati_solution():
    complete = LqrInstance.random(n_agents=3, horizon=8, seed=5, graph="complete")
    assert class_masks(complete, "time_varying_masked").all()
    riccati = solve_finite_horizon_lqr(complete)
    optimum = class_optimum(complete, "time_varying_masked")
    assert optimum.expected_cost == pytest.approx(riccati.expected_cost, rel=1e-9)
    # the cost is flat along gains that act on small second moments, so gains agree less tightly
    np.testing.assert_allclose(optimum.gains, riccati.gains, atol=1e-3)


def test_class_optima_respect_their_structure_and_order(instance):
    optima = {name: class_optimum(instance, name) for name in POLICY_CLASSES}
    for name, optimum in optima.items():
        assert not np.any(optimum.gains[~class_masks(instance, name)]), name
        assert optimum.gradient_norm < 1e-6 and optimum.converged, (name, optimum.message)
    first = optima["time_invariant_full"].gains[0]
    assert np.array_equal(optima["time_invariant_full"].gains, np.broadcast_to(first, instance.gain_shape))
    riccati = solve_finite_horizon_lqr(instance).expected_cost
    zero = instance.expected_cost(np.zeros(instance.gain_shape))
    # diagonal gains are a subset of the masked ones; no class beats the unconstrained optimum
    assert optima["time_varying_masked"].expected_cost <= optima["time_varying_diagonal"].expected_cost + 1e-12
    assert optima["time_invariant_masked"].expected_cost <= optima["time_invariant_diagonal"].expected_cost + 1e-12
    for optimum in optima.values():
        assert riccati - 1e-12 <= optimum.expected_cost < zero


def test_the_cost_with_action_noise_matches_a_monte_carlo_estimate(instance):
    """u = -K x + e, e ~ N(0, s^2 I): simulated step by step against the exact expectation."""
    rng = np.random.default_rng(1)
    gains = 0.3 * rng.standard_normal(instance.gain_shape)
    noise_std = 0.2
    states, disturbances = instance.sample_episode_randomness((40_000,), rng)
    costs = np.zeros(len(states))
    for k in range(instance.horizon):
        actions = -states @ gains[k].T + noise_std * rng.standard_normal((len(states), instance.action_dim))
        costs += np.einsum("ni,ij,nj->n", states, instance.state_cost[k], states)
        costs += np.einsum("ni,ij,nj->n", actions, instance.input_cost[k], actions)
        states = states @ instance.state_matrix.T + actions @ instance.input_matrix.T + disturbances[k]
    costs += np.einsum("ni,ij,nj->n", states, instance.state_cost[instance.horizon], states)
    exact, _ = expected_cost_and_gradient(instance, gains, action_noise_std=noise_std)
    assert exact > instance.expected_cost(gains)
    assert abs(costs.mean() - exact) < 4 * costs.std() / len(costs) ** 0.5


def test_the_gradient_with_action_noise_matches_central_differences(instance):
    rng = np.random.default_rng(2)
    gains = 0.3 * rng.standard_normal(instance.gain_shape)
    _, gradient = expected_cost_and_gradient(instance, gains, action_noise_std=0.1)
    for _ in range(3):
        direction = rng.standard_normal(instance.gain_shape)
        step = 1e-6
        plus, _ = expected_cost_and_gradient(instance, gains + step * direction, action_noise_std=0.1)
        minus, _ = expected_cost_and_gradient(instance, gains - step * direction, action_noise_std=0.1)
        assert np.sum(gradient * direction) == pytest.approx((plus - minus) / (2 * step), rel=1e-6, abs=1e-10)


def test_unconstrained_the_optimum_under_action_noise_is_still_the_riccati_gain():
    """Certainty equivalence: additive noise does not change the optimal LQR gains, only the cost."""
    complete = LqrInstance.random(n_agents=3, horizon=8, seed=5, graph="complete")
    riccati = solve_finite_horizon_lqr(complete)
    optimum = class_optimum(complete, "time_varying_masked", action_noise_std=0.3)
    assert optimum.expected_cost == pytest.approx(
        expected_cost_and_gradient(complete, riccati.gains, action_noise_std=0.3)[0], rel=1e-9
    )
    np.testing.assert_allclose(optimum.gains, riccati.gains, atol=1e-3)


def test_a_negative_action_noise_is_refused_by_name(instance):
    with pytest.raises(ValueError, match="action_noise_std must be finite and non-negative, got -0.1"):
        expected_cost_and_gradient(instance, np.zeros(instance.gain_shape), action_noise_std=-0.1)


def test_the_exploration_bias_experiment_writes_its_table_figure_and_command(tmp_path, capsys):
    import json

    from benchmarl_gaingain.experiments import lqr_exploration_bias

    out = tmp_path / "bias"
    lqr_exploration_bias.main(["--scales", "0.02", "0.01", "--out", str(out)])
    summary = json.loads((out / "exploration_bias.json").read_text())
    assert summary["command"].endswith("--scales 0.02 0.01 --out " + str(out))
    rows = summary["rows"]
    assert [row["exploration_scale"] for row in rows] == [0.01, 0.02]
    for row in rows:
        # the same gain costs more with the noise than without, and the noise can only raise the optimum
        assert row["its_cost_without_noise"] < row["optimum_with_noise"]
        assert row["deterministic_optimum"] < row["optimum_with_noise"]
    assert (out / "exploration_bias.png").stat().st_size > 0 and (out / "exploration_bias.csv").exists()
    with pytest.raises(SystemExit):
        lqr_exploration_bias.main(["--scales", "0.01", "--out", str(out)])
    assert "--overwrite" in capsys.readouterr().err


def test_tied_gains_apply_one_block_to_own_and_neighbour_states(instance):
    tied = class_optimum(instance, "time_invariant_tied")
    n_u, n_x = instance.agent_action_dim, instance.agent_state_dim
    blocks = tied.gains.reshape(instance.horizon, instance.n_agents, n_u, instance.n_agents, n_x)
    for k in range(instance.horizon):
        for i in range(instance.n_agents):
            for j in np.flatnonzero(instance.adjacency[k][i]):
                np.testing.assert_array_equal(blocks[k, i, :, j], blocks[0, i, :, i])
    assert np.any(blocks[0, 0, :, 0])
    # a subset of the time-invariant masked class, so it cannot do better
    assert class_optimum(instance, "time_invariant_masked").expected_cost <= tied.expected_cost + 1e-12


def test_with_one_agent_the_tied_gain_is_the_best_time_invariant_gain():
    single = LqrInstance.random(n_agents=1, horizon=8, seed=4, agent_state_dim=2)
    tied = class_optimum(single, "time_invariant_tied")
    assert tied.expected_cost == pytest.approx(class_optimum(single, "time_invariant_full").expected_cost, rel=1e-9)


def test_unknown_class_is_refused_by_name(instance):
    with pytest.raises(ValueError, match="policy_class must be one of .*'time_varying'"):
        class_optimum(instance, "time_varying")


def test_game_model_costs_agree_with_the_exact_expectation_for_linear_gains():
    game = GameModel("known", 0.2, horizon=10, n_agents=3, instance_seed=2)
    gains = solve_finite_horizon_lqr(game.instance).gains
    with torch.no_grad():
        costs = model_based.episode_costs(game, model_based.time_varying_linear_policy(gains), model_based.sample_episodes(game, 4000, seed=0))
    standard_error = costs.std() / len(costs) ** 0.5
    assert abs(float(costs.mean()) - game.instance.expected_cost(gains)) < 4 * standard_error


def test_proximity_oracle_on_the_known_graph_approaches_the_exact_class_optimum():
    # With the known graph the mask does not depend on the state, so the oracle's gain is a
    # member of the time-invariant masked class: it cannot beat that class's exact optimum,
    # and trained on enough episodes it comes close to it.
    game = GameModel("known", 0.2, horizon=10, n_agents=3, instance_seed=2)
    result = model_based.best_masked_linear_gain(game, n_episodes=500, seed=0, max_iterations=60)
    masks = class_masks(game.instance, "time_invariant_masked")
    exact = game.instance.expected_cost(masks * result.gain)
    optimum = class_optimum(game.instance, "time_invariant_masked").expected_cost
    assert optimum - 1e-12 <= exact < 1.02 * optimum
    assert result.costs[-1] < result.costs[0]


def test_proximity_oracle_masks_its_gain_by_the_state_graph():
    game = GameModel("proximity", 0.2, horizon=4, n_agents=3, instance_seed=0, initial_state_bound=1.0)
    states = torch.tensor([[0.0, 0.1, 0.9], [0.0, 0.5, 0.55]], dtype=torch.float64)
    gain = torch.ones(3, 3, dtype=torch.float64)
    actions = model_based.masked_linear_policy(game, gain)(states, torch.zeros(2, dtype=torch.long))
    # env 0: agents 0 and 1 linked, 2 alone; env 1: 1 and 2 linked, 0 alone
    expected = -torch.tensor([[0.1, 0.1, 0.9], [0.0, 1.05, 1.05]], dtype=torch.float64)
    torch.testing.assert_close(actions, expected)


def test_the_authors_reinforce_gets_no_gradient_from_its_score_term(monkeypatch):
    # rsample with a fixed scale: log pi(u) depends on the noise draw only, so detaching it
    # leaves the gradient unchanged; all of it flows through the dynamics and the cost.
    game = GameModel("proximity", 0.2, horizon=5, n_agents=3, instance_seed=0, initial_state_bound=1.0)
    episodes = model_based.sample_episodes(game, 64, seed=0)
    gain = torch.full((3, 3), 0.1, dtype=torch.float64, requires_grad=True)
    policy = model_based.masked_linear_policy(game, gain)

    def gradient():
        torch.manual_seed(0)
        return torch.autograd.grad(model_based.authors_reinforce_loss(game, policy, episodes, scale=1e-4), gain)[0]

    full = gradient()
    log_prob = torch.distributions.Normal.log_prob
    monkeypatch.setattr(torch.distributions.Normal, "log_prob", lambda self, value: log_prob(self, value).detach())
    torch.testing.assert_close(gradient(), full, rtol=1e-9, atol=0)
    assert full.abs().max() > 0
