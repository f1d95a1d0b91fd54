"""`python eval/paired_test.py`: the 12 comparisons of a policy folder, on the 3v3 game."""

import importlib.util
import shutil
from pathlib import Path

import pandas as pd
import pytest
from benchmarl.algorithms import MappoConfig
from benchmarl.environments import task_config_registry
from benchmarl.experiment import Experiment
from benchmarl.models import MlpConfig

from benchmarl_gaingain.evaluation import exploration_scales
from benchmarl_gaingain.models import AttentionGainConfig
from benchmarl_gaingain.models.radius_gnn import RadiusGnnConfig
from benchmarl_gaingain.policy_io import export_group_policies
from test_evaluation import CLOSE_ATTACK
from test_outputs_cli import Claimed, claimed, strict_json
from test_perimeter_defence import tiny_experiment
from test_plugin import tiny_experiment_config

SCRIPT = Path(__file__).resolve().parents[1] / "eval" / "paired_test.py"
COMMITTED = SCRIPT.parents[1] / "policies"


def load_script():
    spec = importlib.util.spec_from_file_location("paired_test", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def policy_folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("policies")
    relay = AttentionGainConfig.get_from_yaml()
    relay.relay_teammates = True
    models = {"attention_gain": AttentionGainConfig.get_from_yaml(), "attention_gain_relay": relay,
              "mlp": MlpConfig.get_from_yaml(), "radius_gnn": RadiusGnnConfig.get_from_yaml()}
    for name, model in models.items():
        task = task_config_registry["gaingain/simple_tag_3v3"].get_from_yaml()
        task.config["max_steps"] = 15
        experiment = Experiment(
            task=task,
            algorithm_config=MappoConfig.get_from_yaml(),
            model_config=model,
            critic_model_config=MlpConfig.get_from_yaml(),
            seed=0,
            config=tiny_experiment_config(tmp_path_factory.mktemp(name)),
        )
        experiment.run()
        export_group_policies(experiment, root / "mappo" / name)
    return root / "mappo"


def test_all_comparisons_write_table_json_and_figure(policy_folder, tmp_path):
    paired_test = load_script()
    table = paired_test.run_all(policy_folder, episodes=6, seed=0, out=tmp_path)
    assert len(table) == 12
    assert set(table["role"]) == {"pursuer", "evader"} and set(table["challenged"]) == {"mlp", "radius_gnn"}
    assert ((table["wins"] + table["losses"] + table["ties"]) == 6).all()
    saved = pd.read_csv(tmp_path / "paired_tests.csv")
    assert len(saved) == 12 and (tmp_path / "paired_tests.png").stat().st_size > 0
    summary = strict_json((tmp_path / "paired_tests.json").read_text())
    assert summary["comparisons"] == 12 and summary["episodes"] == 6 and "versions" in summary
    # no global MLP here: all 12 are the paper's, one Holm family, never rejecting more than alone
    assert (saved["headline_holm_p_value"] >= saved["p_value"]).all()
    assert not (saved["headline_holm_rejected"] & ~saved["rejected"]).any()
    assert summary["headline_rejected_holm"] == summary["rejected_holm"] == int(saved["headline_holm_rejected"].sum())
    assert summary["alpha"] == 0.05


def test_holm_columns_take_the_papers_12_as_one_family(tmp_path):
    paired_test = load_script()
    # three headline rows and one extra row (a local MLP): the extra row is not in the family
    p_values = [0.01, 0.04, 0.03, 0.001]
    table = pd.DataFrame({"headline": [True, True, True, False], "alpha": 0.05, "p_value": p_values,
                          "all_episodes_p_value": [0.02, 0.2, 0.01, 0.5]})
    holm = paired_test.with_headline_holm(table)
    assert holm["headline_holm_p_value"].iloc[:3].tolist() == pytest.approx([0.03, 0.06, 0.06])
    assert holm["headline_holm_rejected"].tolist() == [True, False, False, False]
    assert holm["all_episodes_headline_holm_p_value"].iloc[:3].tolist() == pytest.approx([0.04, 0.2, 0.03])
    assert holm["all_episodes_headline_holm_rejected"].tolist() == [True, False, True, False]
    assert pd.isna(holm["headline_holm_p_value"].iloc[3]) and table["p_value"].tolist() == p_values  # not in place
    with pytest.raises(ValueError, match=r"must share alpha, got \[0.01, 0.05\]"):
        paired_test.with_headline_holm(table.assign(alpha=[0.05, 0.05, 0.01, 0.05]))


def test_the_relay_variant_is_the_candidate_when_asked_and_writes_a_folder_of_its_own(policy_folder, tmp_path, monkeypatch):
    paired_test = load_script()
    plain = paired_test.load_folder(policy_folder)
    assert paired_test.architectures(plain) == ("attention_gain", "mlp", "radius_gnn")
    relay = paired_test.load_folder(policy_folder, "attention_gain_relay")
    assert paired_test.architectures(relay) == ("attention_gain_relay", "mlp", "radius_gnn")
    table = paired_test.run_all(policy_folder, episodes=4, seed=0, out=tmp_path, policies=relay)
    assert set(table["candidate"]) == {"attention_gain_relay"} and len(table) == 12
    assert set(table["opponent"]) == {"attention_gain_relay", "mlp", "radius_gnn"}
    assert strict_json((tmp_path / "paired_tests.json").read_text())["candidate"] == "attention_gain_relay"
    # both variants' tables of one folder, side by side, never in one place
    monkeypatch.setattr("sys.argv", ["paired_test.py", "--all", str(policy_folder), "--episodes", "2",
                                    "--out", str(tmp_path / "out"), "--ours", "attention_gain_relay"])
    paired_test.main()
    assert (tmp_path / "out" / policy_folder.name / "attention_gain_relay" / "paired_tests.csv").is_file()
    assert not (tmp_path / "out" / policy_folder.name / "paired_tests.csv").exists()
    with pytest.raises(ValueError, match="ours must be one of .*got 'mlp'"):
        paired_test.load_folder(policy_folder, "mlp")


def test_headline_only_plays_the_papers_12_without_the_other_variant(policy_folder, tmp_path):
    paired_test = load_script()
    policies = paired_test.load_folder(policy_folder, headline_only=True)  # no mlp_global/: mlp is the headline MLP
    assert paired_test.architectures(policies) == ("attention_gain", "mlp", "radius_gnn")
    table = paired_test.run_all(policy_folder, episodes=2, seed=0, out=tmp_path, policies=policies)
    assert len(table) == 12 and table["headline"].all()
    summary = strict_json((tmp_path / "paired_tests.json").read_text())
    assert summary["architectures"] == ["attention_gain", "mlp", "radius_gnn"] and summary["headline_comparisons"] == 12
    without_mlp = shutil.copytree(policy_folder, tmp_path / "without_mlp", ignore=shutil.ignore_patterns("mlp"))
    with pytest.raises(FileNotFoundError, match="architecture 'mlp'"):  # still the headline MLP here
        paired_test.load_folder(without_mlp, headline_only=True)


def test_options_of_all_are_refused_with_a_single_comparison(policy_folder, monkeypatch, capsys):
    paired_test = load_script()
    single = ["--role", "pursuer", "--candidate", str(policy_folder / "attention_gain" / "pursuer.pt"),
              "--challenged", str(policy_folder / "mlp" / "pursuer.pt"), "--opponent", str(policy_folder / "mlp" / "evader.pt")]
    for extra in (["--ours", "attention_gain_relay"], ["--headline-only"]):
        monkeypatch.setattr("sys.argv", ["paired_test.py", *single, *extra])
        with pytest.raises(SystemExit):
            paired_test.main()
        assert "choose what --all plays" in capsys.readouterr().err


def test_missing_architecture_is_named(policy_folder, tmp_path):
    paired_test = load_script()
    (tmp_path / "attention_gain").mkdir()
    with pytest.raises(FileNotFoundError, match="architecture 'attention_gain'"):
        paired_test.load_folder(tmp_path)


def test_trained_policies_against_untrained_copies(policy_folder, tmp_path):
    paired_test = load_script()
    table = paired_test.run_against_untrained(policy_folder, episodes=4, seed=0, out=tmp_path)
    assert len(table) == 6  # 3 architectures x 2 roles
    assert all(name.startswith("untrained ") for name in table["challenged"])
    assert (tmp_path / "trained_vs_untrained.csv").exists()


def test_trained_policies_against_their_sampled_selves_report_their_scale(policy_folder, tmp_path):
    paired_test = load_script()
    table = paired_test.run_against_baseline(policy_folder, episodes=4, seed=0, out=tmp_path, baseline="sampled")
    assert len(table) == 6 and all(name.startswith("sampled ") for name in table["challenged"])
    assert (table["candidate_scale_p95"] >= table["candidate_scale_median"]).all()
    # the scales of the deterministic game that the row's candidate played
    row = table.iloc[0]
    policies = paired_test.load_folder(policy_folder)
    trained = policies[row["candidate"], row["role"]]
    scales = exploration_scales(trained, paired_test.fixed_teams(policies, row["candidate"], row["role"]), 4, 0)
    assert row["candidate_scale_median"] == pytest.approx(scales.double().quantile(0.5).item())
    saved = pd.read_csv(tmp_path / "trained_vs_sampled.csv")
    assert saved["candidate_scale_median"].tolist() == pytest.approx(table["candidate_scale_median"].tolist())


def test_random_reference_from_the_command_line(policy_folder, tmp_path, monkeypatch):
    paired_test = load_script()
    monkeypatch.setattr(
        "sys.argv",
        ["paired_test.py", "--all", str(policy_folder), "--episodes", "4", "--out", str(tmp_path),
         "--against-untrained", "--against-random"],
    )
    paired_test.main()
    random = pd.read_csv(tmp_path / "mappo" / "trained_vs_random.csv")
    untrained = pd.read_csv(tmp_path / "mappo" / "trained_vs_untrained.csv")
    assert list(random.columns) == list(untrained.columns)
    assert len(random) == 6 and set(random["challenged"]) == {"random"}
    assert set(random["candidate"]) == {"attention_gain", "mlp", "radius_gnn"}
    assert ((random["wins"] + random["losses"] + random["ties"]) == 4).all()


def test_reference_tests_against_every_opponent(policy_folder, tmp_path):
    paired_test = load_script()
    table = paired_test.run_against_random(policy_folder, episodes=4, seed=0, out=tmp_path, opponents="all")
    assert len(table) == 6 * 4  # (architecture, role) x (3 trained opponents + random ones)
    for _, rows in table.groupby(["candidate", "role"]):
        assert sorted(rows["opponent"]) == ["attention_gain", "mlp", "radius_gnn", "random"]
    assert ((table["wins"] + table["losses"] + table["ties"]) == 4).all()
    assert (tmp_path / "trained_vs_random.png").stat().st_size > 0
    with pytest.raises(ValueError, match="must be one of \\('own', 'all'\\), got 'some'"):
        paired_test.run_against_random(policy_folder, episodes=4, seed=0, out=tmp_path, opponents="some")


def test_committed_mappo_pursuers_beat_random_ones(tmp_path):
    paired_test = load_script()
    # the three architectures of the paper's figure (a global MLP, when committed, is not among them)
    folder = shutil.copytree(COMMITTED / "mappo", tmp_path / "mappo", ignore=shutil.ignore_patterns("mlp_global"))
    # 48 episodes: ours' pursuers tie some of them (a tenth at 450k frames: 55 of 500 in trained_vs_random.csv)
    table = paired_test.run_against_random(folder, episodes=48, seed=0, out=tmp_path / "out")
    assert (tmp_path / "out" / "trained_vs_random.csv").exists() and len(table) == 6
    assert ((table["wins"] + table["losses"] + table["ties"]) == 48).all()
    # catches per episode: at most one per evader (3) and step (100)
    means = table[["candidate_mean_catches", "challenged_mean_catches"]]
    assert ((means >= 0) & (means <= 300)).all().all()
    # stats.wilson_interval contains its estimate by construction (statsmodels' bound alone gave
    # 0.9999999999999999 at a win rate of 1.0 on one machine).
    assert ((table["ci_low"] <= table["win_rate"]) & (table["win_rate"] <= table["ci_high"])).all()
    # The games are chaotic: float rounding differs between machines (CPU, BLAS, torch build) and
    # moves individual catches, so only assertions with wide margins belong here. On the
    # project's machine the pursuers won 37-5, 45-0 and 30-4 (p <= 3e-6, against alpha = 0.05)
    # and caught 13.3, 7.3 and 15.1 per episode against random pursuers' 2.0, 0.6 and 0.8.
    pursuers = table[table["role"] == "pursuer"]
    assert len(pursuers) == 3 and pursuers["rejected"].all()
    assert (pursuers["candidate_mean_catches"] > pursuers["challenged_mean_catches"]).all()


@pytest.fixture(scope="module")
def perimeter_folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("perimeter_policies") / "perimeter"
    for name, model in (("attention_gain", AttentionGainConfig), ("mlp", MlpConfig), ("radius_gnn", RadiusGnnConfig)):
        config = model.get_from_yaml()
        if name == "attention_gain":
            config.token_layout = "perimeter_defence"
        experiment = tiny_experiment(tmp_path_factory.mktemp(name), config, teams=CLOSE_ATTACK)
        experiment.run()
        export_group_policies(experiment, root / name)
    return root


def test_perimeter_comparisons_for_every_team(perimeter_folder, tmp_path):
    paired_test = load_script()
    table = paired_test.run_all(perimeter_folder, episodes=4, seed=0, out=tmp_path)
    assert len(table) == 2 * 3 * 2  # teams x fixed architectures x challenged
    assert list(dict.fromkeys(table["role"])) == ["attacker", "defender"]
    assert ((table["wins"] + table["losses"] + table["ties"]) == 4).all()
    assert {"candidate_mean_breaches", "challenged_mean_breaches"} <= set(table.columns)
    assert (tmp_path / "paired_tests.png").stat().st_size > 0


def test_every_perimeter_team_against_random_actions(perimeter_folder, tmp_path):
    paired_test = load_script()
    table = paired_test.run_against_random(perimeter_folder, episodes=4, seed=0, out=tmp_path)
    assert len(table) == 2 * 3  # teams x architectures
    assert set(table["role"]) == {"attacker", "defender"} and set(table["challenged"]) == {"random"}
    assert ((table["wins"] + table["losses"] + table["ties"]) == 4).all()
    assert (table["challenged_mean_breaches"] >= 0).all() and (tmp_path / "trained_vs_random.csv").exists()


def test_a_comparison_that_ties_every_episode_prints_strict_json(perimeter_folder, monkeypatch, capsys):
    paired_test = load_script()
    defender = str(perimeter_folder / "attention_gain" / "defender.pt")
    monkeypatch.setattr(
        "sys.argv",
        ["paired_test.py", "--role", "defender", "--episodes", "3", "--candidate", defender, "--challenged", defender,
         "--opponent", str(perimeter_folder / "radius_gnn" / "attacker.pt")],
    )
    paired_test.main()
    row = strict_json(capsys.readouterr().out)
    assert row["ties"] == 3 and row["win_rate"] is None and row["ci_low"] is None and row["p_value"] == 1.0


def test_one_perimeter_team_from_the_command_line(perimeter_folder, monkeypatch, capsys):
    paired_test = load_script()
    monkeypatch.setattr(
        "sys.argv",
        ["paired_test.py", "--role", "defender", "--episodes", "3",
         "--candidate", str(perimeter_folder / "attention_gain" / "defender.pt"),
         "--challenged", str(perimeter_folder / "mlp" / "defender.pt"),
         "--opponent", str(perimeter_folder / "radius_gnn" / "attacker.pt")],
    )
    paired_test.main()
    row = strict_json(capsys.readouterr().out)
    assert row["role"] == "defender" and row["opponent"] == "radius_gnn"
    assert row["wins"] + row["losses"] + row["ties"] == 3


def test_perimeter_tables_go_next_to_the_experiment_results():
    paired_test = load_script()
    assert paired_test.default_out(Path("policies/perimeter/quick"), "gaingain/perimeter_defence") == Path("results/perimeter/quick")
    assert paired_test.default_out(Path("policies/mappo"), "gaingain/simple_tag_3v3") == Path("results/simple_tag/mappo")


def test_distinct_policy_folders_never_share_a_default_output_folder():
    paired_test = load_script()
    task = "gaingain/simple_tag_3v3"
    inside = paired_test.default_out(Path("policies/mix/mappo"), task)
    assert inside == Path("results/simple_tag/mix/mappo") != paired_test.default_out(Path("policies/mappo"), task)
    assert paired_test.default_out(Path("policies/mappo").resolve(), task) == Path("results/simple_tag/mappo")
    for outside in ("mix/mappo", "/data/seed1/mappo"):  # both named mappo: no default, --out
        with pytest.raises(ValueError, match=f"{outside} is not inside policies/.*pass --out"):
            paired_test.default_out(Path(outside), task)


def test_a_folder_outside_policies_needs_out(policy_folder, monkeypatch, capsys):
    paired_test = load_script()
    monkeypatch.setattr("sys.argv", ["paired_test.py", "--all", str(policy_folder)])
    with pytest.raises(SystemExit):
        paired_test.main()
    assert "is not inside policies/, so its tables have no default folder: pass --out" in capsys.readouterr().err


def test_two_folders_of_one_name_are_refused_before_anything_runs(policy_folder, tmp_path, monkeypatch, capsys):
    paired_test = load_script()
    copy = shutil.copytree(policy_folder, tmp_path / "seed1" / "mappo")
    monkeypatch.setattr(paired_test, "run_all", claimed)
    monkeypatch.setattr(
        "sys.argv", ["paired_test.py", "--all", str(policy_folder), str(copy), "--out", str(tmp_path / "out")]
    )
    with pytest.raises(SystemExit):
        paired_test.main()
    assert f"{policy_folder} and {copy} would both write {tmp_path / 'out' / 'mappo'}" in capsys.readouterr().err


def test_a_second_run_into_a_folder_with_results_needs_overwrite(policy_folder, tmp_path, monkeypatch, capsys):
    paired_test = load_script()
    earlier = tmp_path / "out" / "mappo"
    earlier.mkdir(parents=True)
    (earlier / "trained_vs_random.csv").write_text("an earlier run's table")
    monkeypatch.setattr(paired_test, "run_all", claimed)
    monkeypatch.setattr(
        "sys.argv", ["paired_test.py", "--all", str(policy_folder), "--out", str(tmp_path / "out"), "--against-random"]
    )
    with pytest.raises(SystemExit):
        paired_test.main()
    assert f"output folder {earlier} already holds trained_vs_random.csv; pass --overwrite" in capsys.readouterr().err
    assert (earlier / "trained_vs_random.csv").read_text() == "an earlier run's table"
    # A command writing other files into the folder (here: no --against-random) is not refused.
    monkeypatch.setattr("sys.argv", ["paired_test.py", "--all", str(policy_folder), "--out", str(tmp_path / "out")])
    with pytest.raises(Claimed):
        paired_test.main()


def test_no_arguments_and_no_policies_folder_says_what_it_looked_for(tmp_path, monkeypatch, capsys):
    paired_test = load_script()
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr("sys.argv", ["paired_test.py"])
    with pytest.raises(SystemExit):
        paired_test.main()
    error = capsys.readouterr().err
    assert "no --all folders given, and no policies/<folder>/attention_gain/" in error and "pass --all FOLDER" in error


@pytest.mark.parametrize("episodes", ["0", "-3"])
def test_episodes_must_be_a_positive_count(episodes, monkeypatch, capsys):
    paired_test = load_script()
    monkeypatch.setattr(paired_test, "run_all", claimed)
    monkeypatch.setattr("sys.argv", ["paired_test.py", "--all", "policies/mappo", "--episodes", episodes])
    with pytest.raises(SystemExit):
        paired_test.main()
    assert f"argument --episodes: {episodes}: expected an integer of at least 1" in capsys.readouterr().err


def test_a_stray_second_file_of_a_role_is_refused(policy_folder, tmp_path):
    paired_test = load_script()
    folder = shutil.copytree(policy_folder, tmp_path / "mappo")
    # an older pursuer left next to the exported one: which one plays would depend on sorting
    shutil.copyfile(folder / "mlp" / "pursuer.pt", folder / "mlp" / "pursuer_old.pt")
    with pytest.raises(ValueError, match=r"mlp/pursuer.pt and .*mlp/pursuer_old.pt both hold the 'pursuer' policy"):
        paired_test.load_folder(folder)


def test_a_policy_in_another_architectures_folder_is_refused(policy_folder, tmp_path):
    paired_test = load_script()
    folder = shutil.copytree(policy_folder, tmp_path / "mappo")
    shutil.copyfile(folder / "mlp" / "evader.pt", folder / "attention_gain" / "evader.pt")
    with pytest.raises(ValueError, match=r"attention_gain/evader.pt holds a 'mlp' policy, but its folder .* is the 'attention_gain'"):
        paired_test.load_folder(folder)


def test_policies_of_another_algorithm_are_refused(policy_folder, tmp_path):
    paired_test = load_script()
    # MAPPO policies in a folder named after MADDPG
    with pytest.raises(ValueError, match=r"named after the algorithm 'maddpg', but its policies were trained with 'mappo'"):
        paired_test.load_folder(shutil.copytree(policy_folder, tmp_path / "maddpg"))
    # one MADDPG pursuer (the committed one, same task) among MAPPO policies
    folder = shutil.copytree(policy_folder, tmp_path / "mappo")
    shutil.copyfile(COMMITTED / "maddpg" / "radius_gnn" / "pursuer.pt", folder / "radius_gnn" / "pursuer.pt")
    with pytest.raises(ValueError, match=r"differ in algorithm: .*'maddpg': \[.*radius_gnn/pursuer.pt'\]"):
        paired_test.load_folder(folder)


def test_heatmap_cells_of_opponents_a_policy_did_not_meet_stay_blank():
    paired_test = load_script()
    # --reference-opponents own: each policy meets its own architecture's opponent only
    # both tie rules in each cell; every episode of the third pair tied: no decisive rate
    table = pd.DataFrame(
        {"role": ["evader"] * 3, "candidate": ["mlp", "radius_gnn", "attention_gain"],
         "opponent": ["mlp", "radius_gnn", "attention_gain"],
         "win_rate": [0.654, 0.07, float("nan")], "rejected": [True, False, False],
         "all_episodes_win_rate": [0.604, 0.05, 0.0], "all_episodes_rejected": [True, False, False]}
    )
    assert paired_test.cell_labels(table) == {(0, 0): "0.65*\n(0.60*)", (1, 1): "0.07\n(0.05)", (2, 2): "n/a\n(0.00)"}


def test_the_main_heatmap_cells_carry_the_wilson_interval_of_the_decisive_rate(tmp_path):
    paired_test = load_script()
    # ours against two challengers, one role, two opponents: rows (role, challenged)
    table = pd.DataFrame(
        {"role": ["pursuer"] * 4, "challenged": ["mlp", "mlp", "radius_gnn", "radius_gnn"],
         "opponent": ["attention_gain", "mlp", "attention_gain", "radius_gnn"],
         "win_rate": [0.581, 0.405, 0.600, float("nan")], "rejected": [True, False, True, False],
         "ci_low": [0.536, 0.361, 0.556, float("nan")], "ci_high": [0.624, 0.450, 0.644, float("nan")],
         "all_episodes_win_rate": [0.548, 0.386, 0.568, 0.0], "all_episodes_rejected": [True, False, True, False]}
    )
    assert paired_test.cell_labels(table, ("role", "challenged"), intervals=True) == {
        (0, 0): "0.58*\n(0.55*)\n[0.54, 0.62]",
        (0, 1): "0.41\n(0.39)\n[0.36, 0.45]",
        (1, 0): "0.60*\n(0.57*)\n[0.56, 0.64]",
        (1, 2): "n/a\n(0.00)",
    }
    paired_test.plot(table, tmp_path / "paired_tests.png", "ours vs challenged")
    assert (tmp_path / "paired_tests.png").stat().st_size > 0
    # a second star where the test also rejects with Holm's correction over the paper's 12
    holm = table.assign(alpha=0.05, headline=True, headline_holm_rejected=[True, False, False, False],
                        all_episodes_headline_holm_rejected=[False, False, True, False])
    assert paired_test.cell_labels(holm, ("role", "challenged"), intervals=True)[0, 0] == "0.58**\n(0.55*)\n[0.54, 0.62]"
    assert paired_test.cell_labels(holm, ("role", "challenged"))[1, 0] == "0.60*\n(0.57**)"
    assert paired_test.star_rule(holm) == "* p <= 0.05 one-sided, each test on its own; ** also with Holm's correction over the paper's 12"
