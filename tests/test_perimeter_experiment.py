"""`python -m benchmarl_gaingain.experiments.perimeter`: every team trained per architecture,
exported, evaluated; the CSV/JSON/PNG files it writes."""

import pandas as pd
import pytest

from benchmarl_gaingain.experiments import perimeter
from benchmarl_gaingain.policy_io import load_group_policy
from test_outputs_cli import strict_json

TINY = perimeter.Settings(iterations=2, envs=2, max_steps=10, epochs=1, minibatch_size=20, evaluation_episodes=4)
TEAMS = ["attacker", "defender", "patroller", "scout"]


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    root = tmp_path_factory.mktemp("perimeter")
    evaluation = perimeter.run(TINY, root / "results", root / "policies", command="pytest")
    return root, evaluation


def test_every_team_of_every_architecture_is_exported(finished):
    root, _ = finished
    for architecture in perimeter.ARCHITECTURES:
        for team in TEAMS:
            policy = load_group_policy(root / "policies" / architecture / f"{team}.pt", scratch=root / "scratch")
            assert policy.group == team and policy.frames == TINY.iterations * TINY.frames_per_iteration
            assert policy.model_name == architecture


def test_training_and_evaluation_tables(finished):
    root, evaluation = finished
    training = pd.read_csv(root / "results" / "training.csv")
    assert len(training) == TINY.iterations * len(perimeter.ARCHITECTURES)  # one row per collected batch
    assert list(training.frames[:2]) == [0, TINY.frames_per_iteration]
    assert {f"return_{team}" for team in TEAMS} | {"breaches", "interceptions", "detections"} <= set(training.columns)
    saved = pd.read_csv(root / "results" / "evaluation.csv")
    assert len(saved) == len(evaluation) == len(perimeter.ARCHITECTURES) * (3 + len(TEAMS) + 1)
    per_episode = saved[saved.metric != "breach_rate"]
    assert (per_episode.n == TINY.evaluation_episodes).all()
    assert (per_episode.ci_low <= per_episode["mean"] + 1e-9).all() and (per_episode["mean"] <= per_episode.ci_high + 1e-9).all()
    summary = strict_json((root / "results" / "summary.json").read_text())
    assert summary["command"] == "pytest" and summary["seed"] == 0 and "torch" in summary["versions"]
    assert set(summary["evaluation"]) == set(perimeter.ARCHITECTURES)
    for name in ("returns.png", "breach_rate.png"):
        assert (root / "results" / name).stat().st_size > 0


def test_breach_rate_uses_a_wilson_interval():
    rate = perimeter.breach_rate(3, 7)
    assert rate["mean"] == 0.3 and rate["n"] == 10
    # Wilson's 95% interval for 3 of 10, by hand: (p + z^2 / 2n -+ z sqrt(p (1 - p) / n + z^2 / 4n^2)) / (1 + z^2 / n)
    assert (rate["ci_low"], rate["ci_high"]) == pytest.approx((0.10779, 0.60323), abs=1e-4)
    assert perimeter.breach_rate(0, 0)["n"] == 0


def test_frames_per_iteration_must_be_whole_episodes(capsys):
    with pytest.raises(SystemExit):
        perimeter.main(["--quick", "--frames-per-iteration", "75"])
    assert "multiple of the episode length 50" in capsys.readouterr().err
