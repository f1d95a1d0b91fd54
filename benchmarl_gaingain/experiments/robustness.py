"""Robustness of an exported policy set to link failures and team-size changes (issue 7).

    OMP_NUM_THREADS=1 python -m benchmarl_gaingain.experiments.robustness --policies policies/mappo \
        [--episodes 100] [--seed 0] [--fixed-opponents attention_gain] [--quick] [--out results/robustness/mappo] \
        [--overwrite]

``--policies`` holds ``<architecture>/<group>.pt`` for every architecture (``policy_io``), all
trained on one task. Nothing is retrained: the trained teams play the task with its robustness
options (``tasks/disruptions.py``):

- link failures: every communication link down independently with probability p in
  {0, 0.1, 0.3, 0.5} at every step (a dropped neighbour looks out of range);
- team changes: one team shrinks or grows mid-episode (for a team of n: n -> n-1 and n -> 1 at
  half time, n-1 -> n at half time), the agents out of play hidden and parked.

Matches: every team played by one architecture (``role`` = all), and the task's varied team
(Simple Tag: the pursuers) played by each architecture against ``--fixed-opponents``'s other
teams (``role`` = that team). All episodes of a setting run as one batched VMAS rollout with
deterministic actions and the same seed for every architecture, so the initial conditions and
the link failures (``disruptions`` draws them independently of the policies) are the same.

Each architecture sees the failures through its own inputs: ``attention_gain`` reads the
observation's visibility flags (a hidden agent is no neighbour), the MLP gets the zeroed
entries, and the GNN, whose graph comes from positions, is switched to read its edges from the
same flags (``RadiusGnn.set_edge_flag_indices``; identical graph when nothing fails).
Optionally, ``attention_gain`` plays with more agents than it was trained with (its parameters
do not depend on the team size; MLP and GNN inputs do, so they have no such row).

The game metric is the task's in ``evaluation.GAMES`` (Simple Tag: cumulative catches; perimeter
defence: breaches); :data:`PROTOCOLS` adds per task the varied team (pursuers; defenders) and the
GNN's flag indices, so a new task plugs in with one entry in each. Writes
``link_failures.csv`` and ``team_changes.csv`` (mean metric per episode with a 95% Student-t
interval over episodes), ``summary.json`` (command, seed, versions, how each architecture
degrades) and ``robustness.png`` to ``--out``: by default ``results/robustness/<policies folder
name>/``, and ``--quick`` its ``quick/`` subfolder, so that a smoke run never replaces the full
results. Files of an earlier run are replaced only with ``--overwrite``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from benchmarl_gaingain import evaluation
from benchmarl_gaingain.models.radius_gnn import RadiusGnn
from benchmarl_gaingain.output_files import atomic_path, claim_output_dir, int_at_least, OutputExistsError, write_json
from benchmarl_gaingain.policy_io import LoadedPolicy
from benchmarl_gaingain.stats import CONFIDENCE, confidence_interval
from benchmarl_gaingain.tasks import perimeter_defence, simple_tag_3v3
from benchmarl_gaingain.versions import package_versions

LINK_FAILURE_PROBABILITIES = (0.0, 0.1, 0.3, 0.5)
QUICK_LINK_FAILURE_PROBABILITIES = (0.0, 0.5)
QUICK_MAX_STEPS = 20  # --quick is a smoke run: short episodes
ALL_TEAMS = "all"
NO_CHANGE = "none"
RESULTS = Path("results/robustness")  # + the policies folder's name
OUTPUT_FILES = ("link_failures.csv", "team_changes.csv", "summary.json", "robustness.png")


# ---------------------------------------------------------------------------------- tasks
@dataclass(frozen=True)
class TaskProtocol:
    """What the experiment needs to know about one task besides its game metric.

    varied_team: the team each architecture plays against the fixed opponents.
    teammate_flag_indices: (group, task config) -> the GNN's edge flags for that group.
    beyond_training: task overrides for a larger team than trained, or None.
    """

    varied_team: str
    teammate_flag_indices: Callable[[str, Mapping], List[int]]
    beyond_training: Optional[Dict[str, int]] = field(default=None)


def simple_tag_flags(group: str, task_config: Mapping) -> List[int]:
    return simple_tag_3v3.teammate_flag_indices(
        group, task_config["num_pursuers"], task_config["num_evaders"], task_config["num_obstacles"]
    )


def perimeter_flags(group: str, task_config: Mapping) -> List[int]:
    return perimeter_defence.teammate_flag_indices(task_config, group)


PROTOCOLS: Dict[str, TaskProtocol] = {
    # Agents out of play are parked far apart outside the arena, so the catch metric's positions
    # never count them.
    "gaingain/simple_tag_3v3": TaskProtocol(
        varied_team="pursuer",
        teammate_flag_indices=simple_tag_flags,
        beyond_training={"num_pursuers": 5},
    ),
    perimeter_defence.TASK_NAME: TaskProtocol(
        varied_team="defender",
        teammate_flag_indices=perimeter_flags,
    ),
}


def protocol_of(task_name: str) -> TaskProtocol:
    if task_name not in PROTOCOLS:
        raise ValueError(f"no robustness protocol for task {task_name!r}; known: {sorted(PROTOCOLS)}")
    return PROTOCOLS[task_name]


# ---------------------------------------------------------------------------------- policies
@dataclass
class PolicySet:
    task_name: str
    task_config: Dict
    policies: Dict[Tuple[str, str], LoadedPolicy]  # (architecture, group)
    architectures: List[str]
    groups: List[str]  # in the task's group order


def load_policy_set(
    folder: Path,
    scratch: Path,
    task_overrides: Optional[Dict] = None,
    only: Optional[Sequence[str]] = None,
) -> PolicySet:
    """Every ``<architecture>/<group>.pt`` under ``folder`` (``only`` these architectures;
    checked against its place by ``evaluation.load_policy_folder``), on the task with
    ``task_overrides``; GNNs read their edges from flags."""
    policies = evaluation.load_policy_folder(folder, only, task_overrides=task_overrides, scratch=scratch)
    first = next(iter(policies.values()))
    groups = list(first.experiment.group_map)
    architectures = list(dict.fromkeys(architecture for architecture, _ in policies))
    for architecture in architectures:
        missing = [g for g in groups if (architecture, g) not in policies]
        if missing:
            raise FileNotFoundError(f"{folder / architecture} has no policy for groups {missing} (groups: {groups})")
    protocol = protocol_of(first.task_name)
    for (architecture, group), policy in policies.items():
        for module in policy.policy.modules():
            if isinstance(module, RadiusGnn):
                module.set_edge_flag_indices(protocol.teammate_flag_indices(group, policy.task_config))
                policy.experiment.model_config.edge_flag_indices = {group: module.edge_flag_indices}
    return PolicySet(first.task_name, dict(first.task_config), policies, architectures, groups)


# ---------------------------------------------------------------------------------- games
def play(policy_set: PolicySet, players: Mapping[str, str], overrides: Mapping, episodes: int, seed: int) -> np.ndarray:
    """The task metric of ``episodes`` games, group g played by architecture ``players[g]``, on
    the task with ``overrides`` (robustness options; the policies are unchanged); [episodes]."""
    task_config = {**policy_set.task_config, **overrides}
    # evaluation.rollout builds the environment from the players' task configs; each keeps its
    # own, so that a group observes as its player was trained (evaluation.players_task_config).
    team = [
        replace(policy, task_config={**policy.task_config, **overrides})
        for policy in (policy_set.policies[players[g], g] for g in policy_set.groups)
    ]
    after_step = evaluation.rollout(team, episodes, seed)
    return evaluation.game_of(policy_set.task_name).metric(after_step, task_config).double().numpy()


def team_change_settings(team_sizes: Mapping[str, int], change_step: int, quick: bool) -> Dict[str, Dict]:
    """Named ``team_changes`` options: for every team of n >= 2, n -> n-1 and n -> 1 at
    ``change_step`` and n-1 -> n at it (quick: n -> n-1 only)."""
    settings = {NO_CHANGE: {}}
    for team, n in team_sizes.items():
        if n < 2:
            continue
        settings[f"{team} {n}->{n - 1} @{change_step}"] = {team: [[change_step, n - 1]]}
        if quick:
            continue
        settings[f"{team} {n - 1}->{n} @{change_step}"] = {team: [[0, n - 1], [change_step, n]]}
        if n > 2:
            settings[f"{team} {n}->1 @{change_step}"] = {team: [[change_step, 1]]}
    return settings


@dataclass
class Match:
    architecture: str
    role: str  # the team(s) the architecture plays: ALL_TEAMS or one group
    opponent: str  # the architecture of the other teams
    players: Dict[str, str]


def matches(policy_set: PolicySet, varied_team: str, fixed: str) -> List[Match]:
    if fixed not in policy_set.architectures:
        raise ValueError(f"--fixed-opponents {fixed!r} is not one of the architectures {policy_set.architectures}")
    found = []
    for architecture in policy_set.architectures:
        found.append(Match(architecture, ALL_TEAMS, architecture, {g: architecture for g in policy_set.groups}))
        players = {g: architecture if g == varied_team else fixed for g in policy_set.groups}
        found.append(Match(architecture, varied_team, fixed, players))
    return found


class Evaluator:
    """Plays each distinct (players, options) game once; rows repeat the cached result.
    ``base_overrides`` apply to every game (--quick's shorter episodes)."""

    def __init__(self, policy_set: PolicySet, episodes: int, seed: int, base_overrides: Mapping):
        self.policy_set, self.episodes, self.seed = policy_set, episodes, seed
        self.base_overrides = dict(base_overrides)
        self.metric_name = evaluation.game_of(policy_set.task_name).metric_name
        self._played: Dict[str, np.ndarray] = {}

    def row(self, match: Match, overrides: Mapping, **setting) -> Dict:
        overrides = {**self.base_overrides, **overrides}
        key = json.dumps([match.players, overrides], sort_keys=True)
        if key not in self._played:
            self._played[key] = play(self.policy_set, match.players, overrides, self.episodes, self.seed)
        values = self._played[key]
        low, high = confidence_interval(values)
        return {
            "task": self.policy_set.task_name,
            "architecture": match.architecture,
            "role": match.role,
            "opponent": match.opponent,
            **setting,
            "metric": self.metric_name,
            "mean": float(values.mean()),
            "ci_low": low,
            "ci_high": high,
            "std": float(values.std(ddof=1)) if len(values) > 1 else math.nan,
            "episodes": len(values),
            "note": "",
        }


# ---------------------------------------------------------------------------------- experiment
def run(
    policies: Path, out: Path, episodes: int, seed: int, fixed_opponents: str, quick: bool, command: str
) -> Tuple[pd.DataFrame, pd.DataFrame, Dict]:
    started = time.perf_counter()
    scratch = Path(tempfile.mkdtemp(prefix="robustness_"))
    policy_set = load_policy_set(policies, scratch)
    protocol = protocol_of(policy_set.task_name)
    base_overrides = {"max_steps": QUICK_MAX_STEPS} if quick else {}
    max_steps = base_overrides.get("max_steps", policy_set.task_config["max_steps"])
    evaluator = Evaluator(policy_set, episodes, seed, base_overrides)
    all_matches = matches(policy_set, protocol.varied_team, fixed_opponents)

    probabilities = QUICK_LINK_FAILURE_PROBABILITIES if quick else LINK_FAILURE_PROBABILITIES
    link_rows = [
        evaluator.row(match, {"link_failure_probability": p}, link_failure_probability=p)
        for match in all_matches
        for p in probabilities
    ]

    any_policy = next(iter(policy_set.policies.values()))
    team_sizes = {g: len(agents) for g, agents in any_policy.experiment.group_map.items()}
    settings = team_change_settings(team_sizes, max_steps // 2, quick)
    team_rows = [
        evaluator.row(match, {"team_changes": changes}, setting=name, team_changes=json.dumps(changes))
        for match in all_matches
        for name, changes in settings.items()
    ]
    team_rows += beyond_training_rows(policies, scratch, protocol, episodes, seed, team_sizes, base_overrides)

    link_table, team_table = pd.DataFrame(link_rows), pd.DataFrame(team_rows)
    for table, name in ((link_table, "link_failures.csv"), (team_table, "team_changes.csv")):
        with atomic_path(out / name) as partial:
            table.to_csv(partial, index=False)
    summary = dict(
        command=command,
        policies=str(policies),
        task=policy_set.task_name,
        seed=seed,
        episodes=episodes,
        quick=quick,
        max_steps=max_steps,
        fixed_opponents=fixed_opponents,
        varied_team=protocol.varied_team,
        metric=evaluator.metric_name,
        confidence=CONFIDENCE,
        interval="Student t over episodes",
        link_failure_probabilities=list(probabilities),
        team_change_settings=settings,
        degradation=degradation(link_table, team_table),
        seconds=time.perf_counter() - started,
        versions=package_versions(),
    )
    write_json(out / "summary.json", summary)
    plot(link_table, team_table, evaluator.metric_name, out / "robustness.png")
    return link_table, team_table, summary


def beyond_training_rows(
    policies: Path,
    scratch: Path,
    protocol: TaskProtocol,
    episodes: int,
    seed: int,
    team_sizes: Mapping[str, int],
    base_overrides: Mapping,
) -> List[Dict]:
    """attention_gain with the task's larger team (same parameters), against its own teams."""
    if protocol.beyond_training is None or not (Path(policies) / "attention_gain").is_dir():
        return []
    larger = load_policy_set(policies, scratch, task_overrides=protocol.beyond_training, only=["attention_gain"])
    evaluator = Evaluator(larger, episodes, seed, base_overrides)
    match = Match("attention_gain", ALL_TEAMS, "attention_gain", {g: "attention_gain" for g in larger.groups})
    sizes = ", ".join(f"{key}={value}" for key, value in protocol.beyond_training.items())
    row = evaluator.row(match, {}, setting=f"{sizes} (trained: {dict(team_sizes)})", team_changes="{}")
    row["note"] = (
        "beyond the trained team size, parameters unchanged; MLP and GNN cannot play it (their "
        "input sizes are fixed by the trained team sizes)"
    )
    return [row]


def degradation(link_table: pd.DataFrame, team_table: pd.DataFrame) -> Dict:
    """Per architecture and role: the metric at every p and under each team change,
    relative to nothing failing (None where the nominal metric is 0)."""
    result = {}
    for (architecture, role), rows in link_table.groupby(["architecture", "role"], sort=False):
        nominal = rows.loc[rows.link_failure_probability == 0, "mean"].iloc[0]
        entry = {f"p={p:g}": value / nominal if nominal else None
                 for p, value in zip(rows.link_failure_probability, rows["mean"])}
        changes = team_table[(team_table.architecture == architecture) & (team_table.role == role)]
        entry.update({name: value / nominal if nominal else None for name, value in zip(changes.setting, changes["mean"])})
        result[f"{architecture} ({role})"] = {"nominal": nominal, "relative_to_nominal": entry}
    return result


LABELS = {"attention_gain": "ours (attention_gain)", "mlp": "MLP", "radius_gnn": "GNN"}


def plot(link_table: pd.DataFrame, team_table: pd.DataFrame, metric_name: str, path: Path) -> None:
    roles = list(dict.fromkeys(link_table.role))
    figure = Figure(figsize=(6 * len(roles), 9), layout="constrained")
    axes = figure.subplots(2, len(roles), squeeze=False)
    architectures = list(dict.fromkeys(link_table.architecture))
    for column, role in enumerate(roles):
        title = "every team one architecture" if role == ALL_TEAMS else (
            f"{role}s vs {link_table[link_table.role == role].opponent.iloc[0]} opponents")
        ax = axes[0, column]
        for offset, architecture in enumerate(architectures):
            rows = link_table[(link_table.role == role) & (link_table.architecture == architecture)]
            x = rows.link_failure_probability + (offset - (len(architectures) - 1) / 2) * 0.006  # side by side
            ax.errorbar(x, rows["mean"], yerr=[rows["mean"] - rows.ci_low, rows.ci_high - rows["mean"]],
                        marker="o", capsize=3, label=LABELS.get(architecture, architecture))
        ax.set(xlabel="link failure probability p", ylabel=f"{metric_name} per episode", title=title)
        ax.legend()
        ax = axes[1, column]
        rows = team_table[team_table.role == role]
        settings = list(dict.fromkeys(rows.setting))
        width = 0.8 / len(architectures)
        for offset, architecture in enumerate(architectures):
            own = rows[rows.architecture == architecture].set_index("setting").reindex(settings)
            x = np.arange(len(settings)) + (offset - (len(architectures) - 1) / 2) * width
            ax.bar(x, own["mean"], width, yerr=[own["mean"] - own.ci_low, own.ci_high - own["mean"]],
                   capsize=2, label=LABELS.get(architecture, architecture))
        ax.set_xticks(np.arange(len(settings)), settings, rotation=30, ha="right", fontsize=8)
        ax.set(ylabel=f"{metric_name} per episode", title=f"team changes: {title}")
        ax.legend(fontsize=8)
    figure.suptitle(f"robustness, {CONFIDENCE:.0%} t intervals over episodes")
    with atomic_path(path) as partial:
        figure.savefig(partial, dpi=120)


def default_out(policies: Path, quick: bool) -> Path:
    return RESULTS / policies.name / ("quick" if quick else "")


def main(argv: Optional[Sequence[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policies", type=Path, required=True, help="folder of <architecture>/<group>.pt")
    parser.add_argument(
        "--episodes", type=int_at_least(2), default=None,
        help="episodes per setting, at least 2 for a confidence interval (default 100; --quick 8)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fixed-opponents", default="attention_gain",
                        help="architecture of the teams the varied team plays against (Simple Tag: the evaders)")
    parser.add_argument("--quick", action="store_true", help=f"p in {{0, 0.5}}, one team change per team, 8 episodes of {QUICK_MAX_STEPS} steps")
    parser.add_argument("--out", type=Path, default=None,
                        help=f"default {RESULTS}/<policies folder name>, with --quick its quick/ subfolder")
    parser.add_argument("--overwrite", action="store_true", help="replace the files of an earlier run in --out")
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    episodes = args.episodes if args.episodes is not None else (8 if args.quick else 100)
    out = args.out or default_out(args.policies, args.quick)
    try:
        claim_output_dir(out, args.overwrite, OUTPUT_FILES)
    except OutputExistsError as error:
        parser.error(str(error))
    command = " ".join(["python -m benchmarl_gaingain.experiments.robustness", *argv])
    link_table, team_table, summary = run(args.policies, out, episodes, args.seed, args.fixed_opponents, args.quick, command)
    columns = ["architecture", "role", "mean", "ci_low", "ci_high"]
    with pd.option_context("display.width", 200, "display.max_columns", 20):
        print(link_table[columns[:2] + ["link_failure_probability"] + columns[2:]].to_string(index=False))
        print(team_table[columns[:2] + ["setting"] + columns[2:]].to_string(index=False))
    print(f"wrote {out} in {summary['seconds']:.0f} s")


if __name__ == "__main__":
    main()
