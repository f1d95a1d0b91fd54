"""The experiments' command lines: --quick writes into folders of its own, a second run into a
folder with results needs --overwrite, and counts must be positive, all checked before any work
(the work is replaced by ``claimed``, so that a command that gets that far fails fast)."""

import json
from pathlib import Path

import pytest

from benchmarl_gaingain.experiments import lqr, navigation, perimeter, robustness
from benchmarl_gaingain.tasks.unicycle_navigation import GAMES
from benchmarl_gaingain.transfer import robotarium


class Claimed(Exception):
    """Raised in place of a command's work: it got past the claim of its output folders."""


def claimed(*args, **kwargs):
    raise Claimed(args)


def strict_json(text: str):
    """``json.loads`` refusing NaN and infinities, as strict JSON readers do."""

    def refuse(constant):
        raise ValueError(f"not strict JSON: {constant}")

    return json.loads(text, parse_constant=refuse)


def test_quick_runs_never_write_into_the_full_runs_folders():
    policies = Path("policies/mappo")
    pairs = [
        (lqr.default_out(quick=True), lqr.default_out(quick=False)),
        (robustness.default_out(policies, quick=True), robustness.default_out(policies, quick=False)),
        (robotarium.default_out(quick=True), robotarium.default_out(quick=False)),
        *(pair for game in GAMES for pair in zip(navigation.default_dirs(game, True), navigation.default_dirs(game, False))),
        *zip(perimeter.default_dirs(quick=True), perimeter.default_dirs(quick=False)),
    ]
    for quick, full in pairs:
        assert quick != full and quick.name == "quick" and quick.parent == full


# (module, arguments with OUT for the output folder, the file an earlier run left there, the
# work); navigation and perimeter also write policies, into their --policy-dir (POLICIES).
SECOND_RUNS = {
    "lqr": (lqr, ["--quick", "--out", "OUT"], "curves.csv", "lqr_task"),
    "robustness": (robustness, ["--policies", "policies/mappo", "--quick", "--out", "OUT"], "summary.json", "run"),
    "navigation compare": (navigation, ["compare", "--quick", "--results-dir", "OUT", "--policy-dir", "POLICIES"],
                           "comparison.png", "compare"),
    "navigation scalability": (navigation, ["scalability", "--results-dir", "OUT"], "scalability.json", "scalability"),
    "navigation per size": (navigation, ["scalability-per-size", "--results-dir", "OUT", "--policy-dir", "POLICIES"],
                            "scalability_per_size.png", "scalability_per_size"),
    "navigation sweep": (navigation, ["sweep", "--results-dir", "OUT"], "sweep.csv", "sweep"),
    "navigation backprop": (navigation, ["backprop", "--results-dir", "OUT"], "backprop.json", "backprop"),
    "perimeter": (perimeter, ["--quick", "--results-dir", "OUT", "--policy-dir", "POLICIES"], "evaluation.csv", "run"),
    "robotarium": (robotarium, ["--policies", "policies/mappo/attention_gain", "--quick", "--out", "OUT"],
                   "transfer.csv", "run"),
    "robotarium export": (robotarium, ["--policies", "policies/mappo/attention_gain", "--export", "OUT"], "game.json",
                          "export_submission"),
}


@pytest.mark.parametrize("case", SECOND_RUNS.values(), ids=SECOND_RUNS.keys())
def test_a_second_run_into_a_folder_with_results_needs_overwrite(case, tmp_path, monkeypatch, capsys):
    module, arguments, earlier, work = case
    monkeypatch.setattr(module, work, claimed)
    monkeypatch.setattr(robotarium, "require_simulator", lambda: None)  # installed or not: the folders are tested
    out = tmp_path / "out"
    out.mkdir()
    (out / earlier).write_text("an earlier run's file")
    folders = {"OUT": str(out), "POLICIES": str(tmp_path / "policies")}
    argv = [folders.get(argument, argument) for argument in arguments]
    with pytest.raises(SystemExit):
        module.main(argv)
    assert f"output folder {out} already holds {earlier}; pass --overwrite" in capsys.readouterr().err
    assert (out / earlier).read_text() == "an earlier run's file"
    with pytest.raises(Claimed):
        module.main([*argv, "--overwrite"])


@pytest.mark.parametrize(
    "module, arguments, earlier, work",
    [
        (navigation, ["compare"], "robots.pt", "compare"),
        (navigation, ["scalability-per-size"], "per_size/4_robots/robots.pt", "scalability_per_size"),
        (perimeter, [], "mlp/scout.pt", "run"),
    ],
    ids=["navigation", "navigation per size", "perimeter"],
)
def test_a_run_that_would_replace_policy_files_needs_overwrite(module, arguments, earlier, work, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(module, work, claimed)
    (tmp_path / "policies" / earlier).parent.mkdir(parents=True)
    (tmp_path / "policies" / earlier).write_text("a policy trained earlier")
    argv = [*arguments, "--results-dir", str(tmp_path / "results"), "--policy-dir", str(tmp_path / "policies")]
    with pytest.raises(SystemExit):
        module.main(argv)
    folder = (tmp_path / "policies" / earlier).parent
    assert f"output folder {folder} already holds {(tmp_path / earlier).name}; pass --overwrite" in capsys.readouterr().err
    with pytest.raises(Claimed):
        module.main([*argv, "--overwrite"])


COUNTS = {
    "lqr": (lqr, ["--episode-budget", "0"], "--episode-budget", 1, "lqr_task"),
    "robustness": (robustness, ["--policies", "policies/mappo", "--episodes", "1"], "--episodes", 2, "run"),
    "navigation": (navigation, ["compare", "--iterations", "0"], "--iterations", 1, "compare"),
    "perimeter iterations": (perimeter, ["--iterations", "-2"], "--iterations", 1, "run"),
    "perimeter episodes": (perimeter, ["--episodes", "0"], "--episodes", 1, "run"),
    "robotarium": (robotarium, ["--policies", "policies/mappo/attention_gain", "--episodes", "0"], "--episodes", 1, "run"),
}


@pytest.mark.parametrize("case", COUNTS.values(), ids=COUNTS.keys())
def test_counts_below_their_minimum_are_refused_by_the_parser(case, monkeypatch, capsys):
    module, argv, option, minimum, work = case
    monkeypatch.setattr(module, work, claimed)
    with pytest.raises(SystemExit):
        module.main(argv)
    assert f"argument {option}: {argv[-1]}: expected an integer of at least {minimum}" in capsys.readouterr().err
