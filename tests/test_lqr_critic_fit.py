"""The critic-fit experiment: its scores against known values, its critic input against the
task's global state, its returns against the game's cost, and its command line."""

import json

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from benchmarl_gaingain.experiments import lqr, lqr_critic_fit
from benchmarl_gaingain.experiments.lqr_model_based import episode_costs
from benchmarl_gaingain.tasks.registry import STATE, STEP_COUNT, TeamState


def test_explained_variances_of_exact_step_mean_and_perfect_values():
    generator = torch.Generator().manual_seed(0)
    returns = torch.randn(30, 200, generator=generator, dtype=torch.float64) + torch.arange(30.0)[:, None]
    perfect = lqr_critic_fit.explained_variances(returns, returns)
    assert perfect == pytest.approx({"explained_variance": 1.0, "explained_within_step": 1.0})
    step_means = returns.mean(dim=1, keepdim=True).expand_as(returns)
    only_the_trend = lqr_critic_fit.explained_variances(returns, step_means)
    centred = returns - step_means
    assert only_the_trend["explained_within_step"] == pytest.approx(0.0, abs=1e-12)
    assert only_the_trend["explained_variance"] == pytest.approx(float(1 - centred.var() / returns.var()))


def test_the_quadratic_reference_explains_returns_that_are_a_quadratic_form_per_step():
    generator = torch.Generator().manual_seed(1)
    states = torch.rand(4, 300, 3, generator=generator, dtype=torch.float64) - 0.5
    forms = torch.randn(4, 3, 3, generator=generator, dtype=torch.float64)
    returns = torch.einsum("kni,kij,knj->kn", states, forms, states) + torch.arange(4.0)[:, None]
    reference = lqr_critic_fit.quadratic_fit_reference(states[:, :200], returns[:, :200], states[:, 200:], returns[:, 200:])
    assert reference["explained_within_step"] == pytest.approx(1.0, abs=1e-9)


def test_the_critic_input_is_the_task_s_global_state():
    """critic_inputs(x, s) is what TeamState writes with state_scale s."""
    generator = torch.Generator().manual_seed(2)
    horizon, n_episodes, n_agents = 30, 7, 5
    states = torch.randn(horizon, n_episodes, n_agents, generator=generator, dtype=torch.float64) / 20
    steps = torch.arange(horizon)[:, None, None].expand(-1, n_episodes, 1)
    written = TeamState("own_state", horizon, state_scale=0.1)._call(TensorDict(
        {"own_state": states.float().unsqueeze(-1), STEP_COUNT: steps}, batch_size=[horizon, n_episodes]
    ))
    np.testing.assert_allclose(lqr_critic_fit.critic_inputs(states, 0.1).numpy(), written[STATE].numpy(), rtol=1e-6)


def test_the_first_return_is_minus_the_scaled_team_cost_of_the_episode():
    """Without exploration noise, each episode's return from k = 0 is -reward_scale / N times the
    cost that lqr_model_based.episode_costs gives the same episode."""
    task = lqr.lqr_task("known", reward_scale=1000.0)
    game = lqr.game_model(task)
    policy = lambda states, step: -0.3 * states  # noqa: E731
    states, returns = lqr_critic_fit.returns_of(game, policy, task.config["reward_scale"], 16, seed=3, exploration_scale=0.0)
    episodes = lqr_critic_fit.sample_episodes(game, 16, seed=3)
    costs = episode_costs(game, policy, episodes)
    np.testing.assert_allclose(returns[0].numpy(), -1000.0 / 5 * costs.numpy(), rtol=1e-12)
    np.testing.assert_array_equal(states[0].numpy(), episodes.initial_states.numpy())


def test_saturated_fractions_count_the_pre_activations_beyond_the_threshold_per_hidden_layer():
    critic = lqr_critic_fit.MLP(in_features=2, out_features=1, num_cells=[4, 3], activation_class=torch.nn.Tanh)
    first, second, last = [m for m in critic.modules() if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for layer in (first, second, last):
            layer.weight.zero_()
        first.bias.copy_(torch.tensor([0.0, 3.5, -4.0, 2.9]))  # two of four beyond 3
        second.bias.fill_(10.0)  # all saturated: the output is a constant
    values, fractions = lqr_critic_fit.saturated_fractions(critic, torch.randn(8, 2))
    assert fractions == {"saturated_layer_1": 0.5, "saturated_layer_2": 1.0}
    assert values.shape == (8, 1) and not any(module._forward_hooks for module in critic.modules())


def test_the_quick_run_writes_its_table_figure_and_command_and_keeps_them(tmp_path, capsys):
    out = tmp_path / "critic_fit"
    lqr_critic_fit.main(["--quick", "--iterations", "5", "--out", str(out)])
    summary = json.loads((out / "critic_fit.json").read_text())
    assert summary["command"] == f"python -m benchmarl_gaingain.experiments.lqr_critic_fit --quick --iterations 5 --out {out}"
    assert summary["scale"] == "quick" and summary["seeds"] == [0] and summary["iterations"] == 5
    cases = {(r["game"], r["policy"], r["critic_state"]) for r in summary["rows"]}
    assert cases == set(lqr_critic_fit.CASES)
    scales = {(r["game"], r["critic_state"]): r["critic_state_scale"] for r in summary["rows"]}
    assert scales[("known", "normalised")] == 0.1 and scales[("known", "raw")] == 1.0
    assert {(r["game"], r["policy"]) for r in summary["references"]} == {case[:2] for case in lqr_critic_fit.CASES}
    assert summary["reward_scale"] == lqr.SETTINGS["full"].reward_scale
    assert all(0.0 <= r[f"saturated_layer_{i}"] <= 1.0 for r in summary["rows"] for i in (1, 2))
    assert (out / "critic_fit.png").stat().st_size > 0 and (out / "critic_fit.csv").exists()
    with pytest.raises(SystemExit):
        lqr_critic_fit.main(["--quick", "--iterations", "5", "--out", str(out)])
    assert "--overwrite" in capsys.readouterr().err
