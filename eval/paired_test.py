"""Paired binomial (sign) tests between exported team policies, for any role of a game.

    python eval/paired_test.py                        # --all for every policies/<folder>/
    python eval/paired_test.py --all policies/mappo   # every comparison, the paper's 12 among them (3v3 Simple Tag)
    python eval/paired_test.py --all policies/mappo --ours attention_gain_relay   # ours relaying teammates
    python eval/paired_test.py --all policies/authors_setting_1e6/mappo --ours attention_gain_global   # every team sees everyone
    python eval/paired_test.py --all policies/maddpg --headline-only   # the 12 alone (no local mlp/ needed)
    python eval/paired_test.py --all policies/perimeter   # every team of the perimeter game
    python eval/paired_test.py --role pursuer --candidate A.pt --challenged B.pt --opponent C.pt
    python eval/paired_test.py --role defender --candidate A.pt --challenged B.pt \
        --opponent attacker.pt patroller.pt scout.pt      # one team, the other teams fixed

A candidate (ours) and a challenged architecture play the same role against the same fixed
opponents on E episodes with identical initial conditions. Per episode a pursuer wins with more
cumulative catches, an evader with fewer; in the perimeter game an attacker team wins with more
breaches, a defence-side team with fewer (``benchmarl_gaingain/evaluation.py``). H0 "the
candidate does not win more than it loses" is tested one-sided (scipy.stats.binomtest), with a
Wilson interval on the win rate, under both tie rules (``stats.TIE_RULES``): ties excluded (the
sign test on decisive episodes, the paper's) and ties as non-wins (wins of all episodes); every
table has both, every figure shows both and prints the rules. Each test is at alpha on its own,
as the paper counts rejections; the paper's 12 are also corrected as one family with Holm's
method (columns ``headline_holm_*``, JSON ``*_holm`` counts, ``**`` in the figure). ``--all`` runs, for every role,
ours against each challenged architecture with the other roles played by each architecture, and
writes paired_tests.csv, paired_tests.json and paired_tests.png. A folder inside ./policies/
writes under results/simple_tag/<its path below policies/> (policies/mappo ->
results/simple_tag/mappo/), the perimeter game's under results/<its path below policies/>
(policies/perimeter -> results/perimeter/); with --out, under OUT/<folder name>/, which any
other folder needs: its name alone would send mix/mappo and /data/seed1/mappo to the same
place. Files of an earlier run are replaced only with --overwrite.

    python eval/paired_test.py --all policies/mappo --against-untrained --against-random

--against-untrained and --against-random also play each trained policy (candidate) against a
reference player in its role (challenged), the other roles played by the trained policies of
the same architecture, and write trained_vs_untrained.csv (the architecture with fresh weights;
an untrained attention_gain with zero_init_gains stands still) and trained_vs_random.csv
(actions uniformly random within the group's bounds, seeded from --seed) next to
paired_tests.csv, with the same columns, each with a heatmap (trained_vs_<baseline>.png).
--against-sampled plays the deterministic action (what every test here plays) against the same
policy sampling its actions from its distribution, as in training (trained_vs_sampled.csv): a
policy whose exploration scale grew large can be much worse deterministic than sampled; its
columns candidate_scale_median and candidate_scale_p95 give the scale of the trained policy's
distribution over the deterministic game (NaN for MADDPG, whose noise is not in the policy). With
--reference-opponents all, each trained policy meets its reference player facing every
architecture's trained opponents and random ones, one row per opponent: teams trained together
can be fitted to each other, so a policy that loses to random actions against its own opponent
may still beat them against every other.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path
from typing import Callable, Dict, List, Optional, Tuple

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402
import torch  # noqa: E402
from tqdm import tqdm  # noqa: E402

from benchmarl_gaingain.evaluation import compare_role, compare_to_reference, exploration_scales, game_of, game_roles, load_policy_folder, RANDOM_OPPONENTS_SEED_OFFSET  # noqa: E402
from benchmarl_gaingain.output_files import atomic_path, claim_output_dir, int_at_least, json_safe, OutputExistsError, write_json  # noqa: E402
from benchmarl_gaingain.policy_io import LoadedPolicy, load_group_policy, random_like, random_teams, sampled_like, untrained_like  # noqa: E402
from benchmarl_gaingain.stats import holm_adjusted, TIE_RULES  # noqa: E402
from benchmarl_gaingain.versions import package_versions  # noqa: E402

CANDIDATE = "attention_gain"
# The suffix policy_io.architecture_name gives the teams trained observing every agent (task
# option full_observation_teams).
GLOBAL = "_global"
# The variants of ours --ours can make the candidate: the plain one, the one that relays its
# teammates' observations (model option relay_teammates), and the one trained in the authors'
# setting, where every team of every architecture observes every agent (issue 20's ablation); a
# variant other than the plain one has its tables in a subfolder of its own.
OURS = (CANDIDATE, "attention_gain_relay", CANDIDATE + GLOBAL)
CHALLENGED = ("mlp", "radius_gnn")
# Played beside a local ours when its folder exists: the paper's centralized MLP, then the
# headline MLP, the local MLP an extra row.
GLOBAL_MLP = "mlp" + GLOBAL
LABELS = {"attention_gain": "ours", "attention_gain_relay": "ours (relay)", "attention_gain_global": "ours (full obs.)",
          "mlp": "MLP", "mlp_global": "MLP (global)", "radius_gnn": "GNN", "radius_gnn_global": "GNN (full obs.)",
          "gnn": "GNN"}
POLICIES = Path("policies")  # the folders with a default output folder lie inside it
# Tasks whose --all tables go next to their experiment's results when --out is not given:
# policies/<path> -> results/<path> (policies/perimeter -> results/perimeter).
MIRRORED_TASKS = ("gaingain/perimeter_defence",)
SIMPLE_TAG_RESULTS = Path("results/simple_tag")  # + the path below policies/ (results/simple_tag/mappo)
# Reference players of "is training better than ...": name -> (player built from a trained
# policy and a seed, its name in the table's challenged column given the trained architecture).
BASELINES: Dict[str, Tuple[Callable[[LoadedPolicy, int], LoadedPolicy], Callable[[str], str]]] = {
    "untrained": (untrained_like, lambda architecture: f"untrained {architecture}"),
    "random": (random_like, lambda architecture: "random"),
    "sampled": (sampled_like, lambda architecture: f"sampled {architecture}"),
}
# Each test rejects at alpha on its own, as the paper counts; these columns say which of the paper's
# 12 (the headline rows, one family) still reject under Holm's correction (stats.holm_adjusted).
HOLM_COLUMNS = {tie: (f"{prefix}headline_holm_p_value", f"{prefix}headline_holm_rejected")
                for tie, prefix in (("decisive", ""), ("all_episodes", "all_episodes_"))}
# Each tie rule's per-test columns of a table: (p-value, rejected at alpha on its own).
TEST_COLUMNS = {"decisive": ("p_value", "rejected"), "all_episodes": ("all_episodes_p_value", "all_episodes_rejected")}
# Opponents of the reference tests: each architecture's own trained teams, or every architecture's and random ones.
REFERENCE_OPPONENTS = ("own", "all")


def load_folder(folder: Path, ours: str = CANDIDATE, headline_only: bool = False) -> dict:
    """The policies under ``folder/<architecture>/`` of ``ours`` (one of :data:`OURS`) and the
    challenged architectures (checked against their place by ``evaluation.load_policy_folder``),
    keyed by (architecture, role); another variant of ours in the folder is left out. With
    ``headline_only``, only the paper's three (:func:`headline_of`): beside a global MLP the local
    one is then neither needed nor loaded."""
    if ours not in OURS:
        raise ValueError(f"ours must be one of {OURS}, got {ours!r}")
    policies = {}
    has_global_mlp = (Path(folder) / GLOBAL_MLP).is_dir()
    wanted = headline_of(ours, has_global_mlp) if headline_only else (ours, *challenged_of(ours, has_global_mlp))
    for (architecture, group), policy in load_policy_folder(folder, wanted).items():
        role_of = {role_group: role for role, role_group in game_roles(policy).items()}
        policies[architecture, role_of[group]] = policy
    for key in itertools.product(architectures(policies), folder_roles(policies)):
        if key not in policies:
            raise FileNotFoundError(f"{folder / key[0]} has no {key[1]} policy")
    return policies


def ours_of(policies: dict) -> str:
    """The variant of ours (:data:`OURS`) the loaded policies hold, :func:`load_folder` loading one."""
    (ours,) = {architecture for architecture, _ in policies if architecture in OURS}
    return ours


def architectures(policies: dict) -> tuple:
    """Ours, then the challenged architectures loaded, in the order of every table: (mlp_global,)
    (mlp,) radius_gnn; beside a global ours, mlp_global radius_gnn_global."""
    loaded = {architecture for architecture, _ in policies}
    ours = ours_of(policies)
    return (ours, *(architecture for architecture in challenged_of(ours, True) if architecture in loaded))


def challenged_of(ours: str, has_global_mlp: bool) -> tuple:
    """The architectures ``ours`` is compared with, in table order. Beside a global ours (the
    authors' setting) the global twins of :data:`CHALLENGED`, as every team there observes
    every agent; beside a local one :data:`CHALLENGED`, after :data:`GLOBAL_MLP` if there is one."""
    if ours.endswith(GLOBAL):
        return tuple(name + GLOBAL for name in CHALLENGED)
    return ((GLOBAL_MLP,) if has_global_mlp else ()) + CHALLENGED


def headline_of(ours: str, has_global_mlp: bool) -> tuple:
    """The paper's three: ``ours``, its MLP (the global one when there is one) and the GNN."""
    first_mlp, *_, gnn = challenged_of(ours, has_global_mlp)
    return ours, first_mlp, gnn


def headline_architectures(policies: dict) -> tuple:
    return headline_of(ours_of(policies), any(architecture == GLOBAL_MLP for architecture, _ in policies))


def folder_roles(policies: dict) -> list:
    """The roles of the game the loaded policies play, in the task's group order."""
    return list(game_roles(next(iter(policies.values()))))


def fixed_teams(policies: dict, architecture: str, role: str) -> list:
    """``architecture``'s policies for every role but ``role``."""
    return [policies[architecture, other] for other in folder_roles(policies) if other != role]


def folder_task(policies: dict) -> str:
    return next(iter(policies.values())).task_name


def output_folder(folder: Path, task_name: str, out: Optional[Path], ours: str = CANDIDATE) -> Path:
    """Where the tables of ``folder`` with ``ours`` as the candidate go: OUT/<folder name>/ with
    ``out``, else :func:`default_out`; a variant of ours other than the plain one adds a subfolder
    of its name, so that the two variants' tables of one policy folder never replace each other."""
    base = out / folder.name if out else default_out(folder, task_name)
    return base if ours == CANDIDATE else base / ours


def default_out(folder: Path, task_name: str) -> Path:
    """The output folder of a policy folder inside ./policies/: results/simple_tag/ (Simple
    Tag) or results/ (:data:`MIRRORED_TASKS`) + its path below policies/, one output folder
    per policy folder. Any other folder has none (ValueError): its tables need --out."""
    try:
        below = folder.resolve().relative_to(POLICIES.resolve())
    except ValueError:
        raise ValueError(
            f"{folder} is not inside {POLICIES}/, so its tables have no default folder: pass --out "
            f"(tables go to OUT/{folder.name}/)"
        ) from None
    return Path("results", below) if task_name in MIRRORED_TASKS else SIMPLE_TAG_RESULTS / below


def output_names(baselines: List[str]) -> List[str]:
    """The files a --all run writes into each output folder."""
    tables = ["paired_tests", *(f"trained_vs_{baseline}" for baseline in baselines)]
    return [*(f"{table}.{kind}" for table in tables for kind in ("csv", "png")), "paired_tests.json"]


def write_table(table: pd.DataFrame, path: Path) -> None:
    with atomic_path(path) as partial:
        table.to_csv(partial, index=False)


def run_all(folder: Path, episodes: int, seed: int, out: Path, policies: Optional[dict] = None) -> pd.DataFrame:
    """Every comparison of the folder's policies (``load_folder(folder)`` unless given)."""
    policies = policies or load_folder(folder)
    rows = []
    everyone = architectures(policies)
    ours = everyone[0]
    plan = list(itertools.product(folder_roles(policies), everyone, everyone[1:]))
    headline = headline_architectures(policies)
    for role, opponent_arch, challenged_arch in tqdm(plan, desc=f"paired tests {folder}"):
        candidate, challenged = policies[ours, role], policies[challenged_arch, role]
        opponents = fixed_teams(policies, opponent_arch, role)
        started = time.perf_counter()
        comparison = compare_role(candidate, challenged, opponents, role, episodes=episodes, seed=seed)
        rows.append(
            {
                **comparison.to_row(),
                # the paper's 12: challenged and opponents among its three architectures
                "headline": challenged_arch in headline and opponent_arch in headline,
                "seconds": time.perf_counter() - started,
                "candidate_frames": candidate.frames,
                "challenged_frames": challenged.frames,
                "opponent_frames": "/".join(str(opponent.frames) for opponent in opponents),  # one per fixed team
            }
        )
    table = with_headline_holm(pd.DataFrame(rows))
    alpha = float(table["alpha"].iloc[0])
    headline_counts = rejection_counts(table[table["headline"]], alpha)
    write_table(table, out / "paired_tests.csv")
    write_json(
        out / "paired_tests.json",
        {
            "command": " ".join(["python", *sys.argv]),
            "policies": str(folder),
            "candidate": ours,
            "architectures": list(everyone),
            "episodes": episodes,
            "seed": seed,
            # all comparisons as one family, then the paper's 12 (headline_*): each test on its own
            # and with Holm's correction within the family
            **rejection_counts(table, alpha),
            "headline_architectures": list(headline),
            "headline_comparisons": int(table["headline"].sum()),
            **{f"headline_{key}": count for key, count in headline_counts.items()},
            "alpha": alpha,
            "tie_rules": {"rejected": TIE_RULES["decisive"], "rejected_all_episodes": TIE_RULES["all_episodes"]},
            "comparisons": len(table),
            "versions": package_versions(),
        },
    )
    plot(table, out / "paired_tests.png", f"{folder.name}: {LABELS[ours]} vs challenged ({episodes} paired episodes)", ours)
    return table


def rejection_counts(family: pd.DataFrame, alpha: float) -> Dict[str, int]:
    """Nulls rejected among the ``family`` of comparisons under each tie rule, each test at
    ``alpha`` on its own and with Holm's correction over the family."""
    counts = {}
    for tie, (p_column, rejected_column) in TEST_COLUMNS.items():
        key = "rejected" if tie == "decisive" else f"rejected_{tie}"
        counts[key] = int(family[rejected_column].sum())
        counts[f"{key}_holm"] = int(holm_adjusted(family[p_column], alpha)[1].sum())
    return counts


def with_headline_holm(table: pd.DataFrame) -> pd.DataFrame:
    """``table`` with :data:`HOLM_COLUMNS`: Holm's adjusted p-value and decision of each of the
    paper's 12 under each tie rule, the 12 as one family (NaN and False on the other rows)."""
    alphas = table["alpha"].unique()
    if len(alphas) != 1:
        raise ValueError(f"the comparisons of one table must share alpha, got {sorted(float(a) for a in alphas)}")
    table = table.copy()
    headline = table["headline"].to_numpy(dtype=bool)
    for tie, (p_column, rejected_column) in HOLM_COLUMNS.items():
        adjusted, rejected = holm_adjusted(table.loc[headline, TEST_COLUMNS[tie][0]], float(alphas[0]))
        table[p_column], table[rejected_column] = float("nan"), False
        table.loc[headline, p_column], table.loc[headline, rejected_column] = adjusted, rejected
    return table


def reference_opponents(policies: dict, architecture: str, role: str, which: str, seed: int) -> list:
    """The fixed teams a trained policy meets its reference player against: ``own``, those of
    its architecture; ``all``, those of every architecture, then random players (seeded)."""
    if which not in REFERENCE_OPPONENTS:
        raise ValueError(f"reference opponents must be one of {REFERENCE_OPPONENTS}, got {which!r}")
    if which == "own":
        return [fixed_teams(policies, architecture, role)]
    trained = [fixed_teams(policies, other, role) for other in architectures(policies)]
    return [*trained, random_teams(trained[0], seed)]


def run_against_baseline(
    folder: Path,
    episodes: int,
    seed: int,
    out: Path,
    baseline: str,
    policies: Optional[dict] = None,
    opponents: str = "own",
) -> pd.DataFrame:
    """Each trained policy against the ``baseline`` player (:data:`BASELINES`) in its role
    (:func:`compare_to_reference`), facing the :func:`reference_opponents`; writes
    trained_vs_<baseline>.csv."""
    build, label = BASELINES[baseline]
    policies = policies or load_folder(folder)
    plan = [
        (architecture, role, trained, teams)
        for (architecture, role), trained in sorted(policies.items())
        for teams in reference_opponents(policies, architecture, role, opponents, seed + RANDOM_OPPONENTS_SEED_OFFSET)
    ]
    rows = []
    for architecture, role, trained, teams in tqdm(plan, desc=f"trained vs {baseline} {folder}"):
        comparison = compare_to_reference(trained, build, teams, role, episodes, seed)
        row = {**comparison.to_row(), "challenged": label(architecture), "trained_frames": trained.frames}
        if baseline == "sampled":
            row.update(scale_summary(trained, teams, episodes, seed))
        rows.append(row)
    table = pd.DataFrame(rows)
    write_table(table, out / f"trained_vs_{baseline}.csv")
    plot_reference(table, out / f"trained_vs_{baseline}.png", title=f"{folder.name}: trained vs {baseline} ({episodes} paired episodes)")
    return table


def scale_summary(trained: LoadedPolicy, teams: list, episodes: int, seed: int) -> dict:
    """The exploration scale the trained policy's distribution has over the deterministic game
    (the candidate's side of the sampled comparison, same seed): its median and 95th
    percentile, NaN for a policy without one (MADDPG)."""
    scales = exploration_scales(trained, teams, episodes, seed)
    if scales is None:
        return {"candidate_scale_median": float("nan"), "candidate_scale_p95": float("nan")}
    median, p95 = scales.double().quantile(torch.tensor([0.5, 0.95], dtype=torch.float64)).tolist()
    return {"candidate_scale_median": median, "candidate_scale_p95": p95}


def run_against_untrained(
    folder: Path, episodes: int, seed: int, out: Path, policies: Optional[dict] = None, opponents: str = "own"
) -> pd.DataFrame:
    """Is training better than random weights? (untrained copies of each architecture)"""
    return run_against_baseline(folder, episodes, seed, out, "untrained", policies, opponents)


def run_against_random(
    folder: Path, episodes: int, seed: int, out: Path, policies: Optional[dict] = None, opponents: str = "own"
) -> pd.DataFrame:
    """Is training better than random actions? (uniform within the action bounds)"""
    return run_against_baseline(folder, episodes, seed, out, "random", policies, opponents)


def plot(table: pd.DataFrame, path: Path, title: str, ours: str = CANDIDATE) -> None:
    """Heatmap of the win rate of ``ours`` (the candidate variant) per (role, challenged
    architecture) row and fixed opponent column, each cell with both tie rules and the Wilson
    interval of the decisive-episodes rate."""
    name = LABELS[ours]
    plot_grid(table, path, title, ("role", "challenged"), f"win rate of {name}, ties excluded",
              row_label=lambda role, challenged: f"{name} {role}\nvs {LABELS.get(challenged, challenged)}", intervals=True)


def star_rule(table: pd.DataFrame) -> str:
    """What the stars of :func:`cell_labels` mean for ``table``."""
    rule = f"* p <= {table['alpha'].iloc[0]:g} one-sided, each test on its own" if "alpha" in table else "* H0 rejected"
    return rule + ("; ** also with Holm's correction over the paper's 12" if HOLM_COLUMNS["decisive"][1] in table else "")


def cell_labels(table: pd.DataFrame, index: Tuple[str, str] = ("role", "candidate"), intervals: bool = False) -> Dict[Tuple[int, int], str]:
    """"0.83*" over "(0.61)" per (row, column) of the ``index`` x opponent grid of a table: the win
    rate with ties excluded, then with ties as non-wins, each starred where it rejects H0 (twice
    where it also rejects with Holm's correction, for tables with :data:`HOLM_COLUMNS`), and with
    ``intervals`` the Wilson interval of the first below; opponents a policy did not meet (with
    --reference-opponents own, every other architecture's) stay blank."""
    def grid(column):
        return table.pivot_table(index=list(index), columns="opponent", values=column, sort=False, dropna=False)

    def flags(column):  # 0 or 1 per cell, 0 where the policy did not meet that opponent
        return grid(column).fillna(0).astype(int)

    def stars(tie):  # 0, 1 or 2 per cell
        rejected = flags(TEST_COLUMNS[tie][1])
        holm = HOLM_COLUMNS[tie][1]
        return rejected + flags(holm) if holm in table else rejected

    rates, all_rates = grid("win_rate"), grid("all_episodes_win_rate")
    rejected, all_rejected = stars("decisive"), stars("all_episodes")
    lows, highs = (grid("ci_low"), grid("ci_high")) if intervals else (None, None)
    def label(frame, stars, row, column):  # no decisive episode: no decisive rate
        value = frame.iat[row, column]
        return ("n/a" if pd.isna(value) else f"{value:.2f}") + "*" * int(stars.iat[row, column])

    def interval(row, column):
        low, high = lows.iat[row, column], highs.iat[row, column]
        return "" if pd.isna(low) else f"\n[{low:.2f}, {high:.2f}]"

    return {
        (row, column): f"{label(rates, rejected, row, column)}\n({label(all_rates, all_rejected, row, column)})"
        + (interval(row, column) if intervals else "")
        for row in range(rates.shape[0])
        for column in range(rates.shape[1])
        if pd.notna(all_rates.iat[row, column])
    }


def plot_reference(table: pd.DataFrame, path: Path, title: str) -> None:
    """Win rate of each trained policy (row) over its reference player, per fixed opponent (column)."""
    plot_grid(table, path, title, ("role", "candidate"), "win rate of the trained policy, ties excluded",
              row_label=lambda role, candidate: f"{LABELS.get(candidate, candidate)} {role}", intervals=False)


def plot_grid(
    table: pd.DataFrame, path: Path, title: str, index: Tuple[str, str], colour_label: str, row_label, intervals: bool
) -> None:
    """The ``index`` x opponent heatmap of ``table``'s win rates, each cell labelled by ``cell_labels``."""
    rates = table.pivot_table(index=list(index), columns="opponent", values="win_rate", sort=False, dropna=False)
    fig, ax = plt.subplots(figsize=(1.4 * rates.shape[1] + 3.8, (0.85 if intervals else 0.6) * rates.shape[0] + 2.2))
    image = ax.imshow(rates.to_numpy(dtype=float), cmap="RdBu", vmin=0, vmax=1, aspect="auto")
    for (row, column), label in cell_labels(table, index, intervals).items():
        ax.text(column, row, label, ha="center", va="center", fontsize=7 if intervals else 8)
    ax.set_xticks(range(rates.shape[1]), [f"opp.\n{LABELS.get(c, c)}" for c in rates.columns], fontsize=8)
    ax.set_yticks(range(rates.shape[0]), [row_label(*key) for key in rates.index], fontsize=8)
    fig.colorbar(image, ax=ax, label=colour_label)
    ax.set_title(title, fontsize=10)
    legend = f"top: {TIE_RULES['decisive']}\n({'middle' if intervals else 'bottom'}): {TIE_RULES['all_episodes']}\n{star_rule(table)}"
    if intervals:
        legend += "\n[bottom]: Wilson 95% interval of the top rate"
    fig.text(0.01, 0.01, legend, fontsize=6, va="bottom")
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    with atomic_path(path) as partial:
        fig.savefig(partial, dpi=120)
    plt.close(fig)


def default_folders(parser: argparse.ArgumentParser, ours: str = CANDIDATE) -> List[Path]:
    """Without --all: every policies/<folder>/ that holds an ``ours`` folder (attention_gain/)."""
    folders = sorted(p for p in POLICIES.iterdir() if p.is_dir() and (p / ours).is_dir()) if POLICIES.is_dir() else []
    if not folders:
        parser.error(
            f"no --all folders given, and no {POLICIES}/<folder>/{ours}/ in {Path.cwd()}: run from the "
            f"repository root, or pass --all FOLDER (a folder with {ours}/, {'/, '.join(challenged_of(ours, False))}/)"
        )
    return folders


def planned_runs(
    parser: argparse.ArgumentParser, folders: List[Path], out: Optional[Path], ours: str = CANDIDATE,
    headline_only: bool = False,
) -> Dict[Path, Tuple[dict, Path]]:
    """Policy folder -> (its loaded policies, its output folder), refusing two folders that would
    write the same output folder before anything runs."""
    plan, writers = {}, {}
    for folder in folders:
        if not folder.is_dir():
            parser.error(f"--all {folder}: no such folder")
        policies = load_folder(folder, ours, headline_only)
        try:
            destination = output_folder(folder, folder_task(policies), out, ours)
        except ValueError as error:
            parser.error(str(error))
        if destination.resolve() in writers:
            parser.error(
                f"{writers[destination.resolve()]} and {folder} would both write {destination}: "
                "run them one at a time with different --out"
            )
        writers[destination.resolve()] = folder
        plan[folder] = policies, destination
    return plan


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--all", type=Path, nargs="*", help="policy folders policies/<algorithm>")
    parser.add_argument("--role", help="pursuer or evader (Simple Tag); a team's name (perimeter defence)")
    parser.add_argument("--candidate", type=Path)
    parser.add_argument("--challenged", type=Path)
    parser.add_argument("--opponent", type=Path, nargs="+", help="the fixed policy of every other role")
    parser.add_argument("--episodes", type=int_at_least(1), default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--out", type=Path, help="tables go to OUT/<folder name>; default, for a folder inside policies/, "
        "results/simple_tag/<path below policies/> (Simple Tag), results/<path below policies/> (perimeter)"
    )
    parser.add_argument("--overwrite", action="store_true", help="replace the tables of an earlier run")
    parser.add_argument(
        "--ours", choices=OURS,
        help=f"the variant of ours that is the candidate of --all (its folder in each policy folder; default {CANDIDATE}); "
        f"another variant's tables go to a subfolder of its name in the output folder; {OURS[2]} (the authors' setting, "
        f"every team observing every agent) plays the global twins of {', '.join(CHALLENGED)}",
    )
    parser.add_argument(
        "--headline-only", action="store_true",
        help="--all plays only the paper's 12 comparisons: ours against its MLP (mlp_global/ when the folder has "
        "it, else mlp/) and the GNN, the other roles played by those three; beside mlp_global/ no mlp/ is needed",
    )
    parser.add_argument(
        "--against-untrained", action="store_true", help="also test each trained policy against untrained weights"
    )
    parser.add_argument(
        "--against-random", action="store_true", help="also test each trained policy against uniformly random actions"
    )
    parser.add_argument(
        "--against-sampled", action="store_true",
        help="also test each trained policy's deterministic actions against its own actions sampled as in "
        "training (MAPPO: from its distribution; MADDPG: with its exploration noise)",
    )
    parser.add_argument(
        "--reference-opponents", choices=REFERENCE_OPPONENTS, default="own",
        help="opponents of the --against-* tests: the same architecture's trained teams (own), or every "
        "architecture's and random ones (all)",
    )
    args = parser.parse_args()

    single = (args.role, args.candidate, args.challenged, args.opponent)
    if any(single):
        if not all(single):
            parser.error("a single comparison needs --role, --candidate, --challenged and --opponent")
        if args.ours or args.headline_only or args.all is not None:
            parser.error("--ours, --headline-only and --all choose what --all plays; a single comparison "
                         "(--role, --candidate, --challenged, --opponent) plays the files it names")
        candidate = load_group_policy(args.candidate)
        challenged = load_group_policy(args.challenged, expected_task=candidate.task_name)
        opponents = [load_group_policy(path, expected_task=candidate.task_name) for path in args.opponent]
        if args.role not in game_roles(candidate):
            parser.error(f"--role {args.role!r}: the roles of {candidate.task_name!r} are {list(game_roles(candidate))}")
        row = compare_role(candidate, challenged, opponents, args.role, args.episodes, args.seed).to_row()
        # strict JSON: the win rate and its interval are NaN, written null, when every episode ties
        print(json.dumps(json_safe(row), indent=2, allow_nan=False))
        return
    baselines = [name for name in BASELINES if getattr(args, f"against_{name}")]
    ours = args.ours or CANDIDATE
    plan = planned_runs(parser, args.all or default_folders(parser, ours), args.out, ours, args.headline_only)
    try:
        for _, out in plan.values():
            claim_output_dir(out, args.overwrite, output_names(baselines))
    except OutputExistsError as error:
        parser.error(str(error))
    for folder, (policies, out) in plan.items():
        table = run_all(folder, args.episodes, args.seed, out, policies)
        print(table[["role", "challenged", "opponent", "wins", "losses", "ties", "win_rate", "p_value", "rejected",
                     "all_episodes_win_rate", "all_episodes_p_value", "all_episodes_rejected"]].to_string(index=False))
        alpha = float(table["alpha"].iloc[0])
        for name, part in (("all comparisons", table), ("the paper's 12", table[table["headline"]])):
            counts = rejection_counts(part, alpha)
            print(f"{folder}, {name}: {counts['rejected']} of {len(part)} nulls rejected at {alpha} each, "
                  f"{counts['rejected_holm']} with Holm's correction ({TIE_RULES['decisive']}); "
                  f"{counts['rejected_all_episodes']} and {counts['rejected_all_episodes_holm']} of {len(part)} "
                  f"({TIE_RULES['all_episodes']})")
        metric = game_of(folder_task(policies)).metric_name
        means = [f"candidate_mean_{metric}", f"challenged_mean_{metric}"]
        for baseline in baselines:
            against = run_against_baseline(
                folder, args.episodes, args.seed, out, baseline, policies, args.reference_opponents
            )
            print(against[["role", "candidate", "challenged", "opponent", *means, "win_rate", "rejected",
                           "all_episodes_win_rate", "all_episodes_rejected"]].to_string(index=False))


if __name__ == "__main__":
    main()
