"""The bounded planner (baselines.bounded_plan): controls within their bounds, descent from its
start, the optimum where it is known, and bad input."""

import pytest
import torch

from benchmarl_gaingain.baselines.bounded_plan import bounded_plan
from benchmarl_gaingain.baselines.dp_ilqr import DTYPE, ILQRSettings, NavigationProblem, dp_ilqr, paper_instance

AT_REST = torch.zeros(4, dtype=DTYPE)


def _robot(goal_x: float, horizon: int = 20) -> NavigationProblem:
    goal = torch.tensor([[goal_x, 0.0, 0.0, 0.0]], dtype=DTYPE)
    return NavigationProblem(AT_REST.unsqueeze(0), goal, horizon=horizon)


def test_a_robot_at_rest_on_its_goal_stays_there():
    """Zero controls cost nothing there, and every other plan costs more: the planner reaches
    them from random controls."""
    problem = _robot(goal_x=0.0)
    start = 0.5 * torch.rand(problem.horizon, 1, 2, dtype=DTYPE, generator=torch.Generator().manual_seed(0))
    result = bounded_plan(problem, (1.0, 1.0), start)
    assert result.start_potential > 0 and result.converged
    assert result.potential == pytest.approx(0.0, abs=1e-8)
    torch.testing.assert_close(result.us, torch.zeros_like(result.us), atol=1e-4, rtol=0)


def test_a_far_goal_pins_the_acceleration_at_its_bound():
    """With the goal 100 m straight ahead and a bound of 0.01 m/s^2, each early step's
    acceleration lowers the position error of every later step by more than it costs, so the
    plan holds it at the bound; turning has no use (the goal is on the heading)."""
    problem = _robot(goal_x=100.0)
    result = bounded_plan(problem, (0.01, 1.0), torch.zeros(problem.horizon, 1, 2, dtype=DTYPE))
    assert (result.us[: problem.horizon // 2, 0, 0] == 0.01).all()
    assert (result.us[..., 1] == 0).all()


def test_plans_stay_within_the_bounds_and_descend_from_dp_ilqr():
    """On the paper game DP-iLQR's plan leaves the bounds; the bounded plan costs no more than
    that plan clamped to them, and every control is inside."""
    problem, _ = paper_instance(4, seed=1)
    start = dp_ilqr(problem, settings=ILQRSettings(max_iterations=20)).us
    bounds = (0.5, 0.5)
    assert (start.abs() > 0.5).any()
    result = bounded_plan(problem, bounds, start)
    assert result.us.abs().max() <= 0.5
    assert result.potential <= result.start_potential
    assert result.potential == pytest.approx(problem.potential(problem.rollout(result.us), result.us).item())


@pytest.mark.parametrize(
    "bounds, shape, message",
    [((1.0, 0.0), (20, 1, 2), "expected two positive bounds"), ((1.0, 1.0), (19, 1, 2), "expected (20, 1, 2) (K, N, 2)")],
)
def test_bad_bounds_and_start_shapes_are_refused(bounds, shape, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        bounded_plan(_robot(goal_x=1.0), bounds, torch.zeros(shape, dtype=DTYPE))
