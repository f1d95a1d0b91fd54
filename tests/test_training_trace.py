"""TrainingTrace records one value per iteration and series, and the navigation experiment puts
them beside the cost of the iteration they trained."""

import math
from dataclasses import replace

import pytest

from benchmarl_gaingain.experiments import navigation
from benchmarl_gaingain.training_trace import TrainingTrace


@pytest.fixture(scope="module")
def trained_rows(tmp_path_factory):
    settings = replace(navigation.QUICK, iterations=3, envs=4, epochs=1, evaluation_instances=2, learn_scale=True)
    experiment, evaluator = navigation.train(settings, str(tmp_path_factory.mktemp("run")), n_agents=2)
    experiment.close()
    return settings, evaluator.rows


def test_every_trained_iteration_has_its_trace_and_the_untrained_policy_none(trained_rows):
    settings, rows = trained_rows
    assert [row["iteration"] for row in rows] == [0, 1, 2, 3]
    assert all(math.isnan(rows[0][key]) for key in TrainingTrace.SERIES)
    for row in rows[1:]:
        assert math.isfinite(row["explained_variance"])  # read from the loss's output, not left NaN
        assert 0.0 <= row["clip_fraction"] <= 1.0  # a fraction: not some other entry of the loss's output
        assert row["mean_reward"] < 0.0  # every step of the game costs something
        assert row["mean_exploration_scale"] > 0.0
    # the first batch is collected before any update: its scale is near scale_mapping's value
    # at 0 (the scale head depends on the observation, so not exactly)
    assert 0.5 * settings.exploration_scale < rows[1]["mean_exploration_scale"] < 2 * settings.exploration_scale
    # a learned scale moves from one batch to the next
    assert len({row["mean_exploration_scale"] for row in rows[1:]}) == 3
