"""Export trained BenchMARL runs as policy files: policies/<algorithm>/<architecture>/<group>.pt

    python -m benchmarl_gaingain.export_policies multirun/2026-12-13/10-00-00 --out policies
    python -m benchmarl_gaingain.export_policies RUNS --out policies --select better-than-random

Every folder below the given ones that holds BenchMARL checkpoints is one run. Its checkpoint is
reloaded (with the hydra config saved next to it) and each group's policy is written with its
task, algorithm and model configs and the frames it was trained for.

Which checkpoint (``--select``):

- ``latest``: the last one the run wrote.
- ``better-than-random``: the latest checkpoint at which every team beats a player of uniformly
  random actions in its role (one-sided sign test, H0 rejected at ``--alpha``), facing the teams
  trained with it and facing random teams, on ``--validation-episodes`` paired episodes from
  ``--validation-seed`` (apart from the paired tests' seed 0, so the selection does not see the
  test episodes). Self-play does not improve monotonically: teams trained together fit each other,
  and a MAPPO policy can let its exploration scale grow until its deterministic action (the one the
  tests play) no longer says what the stochastic policy does. The checkpoints are tried from the
  latest back, among those the run kept (BenchMARL keeps the last 3 unless trained with
  ``experiment.keep_checkpoints_num=null``); every one tried is a row group of ``selection.csv``
  next to the exported files, plotted over frames in ``selection.png``, and ``selection.json``
  gives the run, the seeds and the chosen frames. A run with no checkpoint that passes writes its
  ``selection.csv`` and ``selection.png`` into its run folder;
  once every run is tried, those runs are one error naming each and its table.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Callable, Dict, List, Sequence, Tuple

import pandas as pd
from benchmarl.hydra_config import reload_experiment_from_file
from matplotlib.figure import Figure
from tqdm import tqdm

from benchmarl_gaingain.evaluation import compare_to_reference, game_roles, RANDOM_OPPONENTS_SEED_OFFSET
from benchmarl_gaingain.policy_io import LoadedPolicy, export_group_policies, load_group_policy, model_name, random_like, random_teams
from benchmarl_gaingain.versions import package_versions

SELECTIONS = ("latest", "better-than-random")
SCRATCH = Path("/tmp/benchmarl_gaingain_selection")
# better-than-random's validation games and test level, by export_runs' argument names
VALIDATION = {"validation_episodes": 200, "validation_seed": 1000, "alpha": 0.05}
Teams = Dict[str, LoadedPolicy]  # role -> the policy playing it


class NoCheckpointBetterThanRandom(ValueError):
    """No checkpoint of a run passed; ``table`` holds every test of every checkpoint tried."""

    def __init__(self, message: str, table: pd.DataFrame):
        super().__init__(message)
        self.table = table


def checkpoint_frames(checkpoint: Path) -> int:
    return int(checkpoint.stem.removeprefix("checkpoint_"))


def run_checkpoints(roots: List[Path]) -> Dict[Path, List[Path]]:
    """Every run folder below ``roots`` -> its checkpoints, oldest first."""
    runs: Dict[Path, List[Path]] = {}
    for root in roots:
        if not root.exists():
            raise FileNotFoundError(f"run folder {root} does not exist")
        for checkpoint in root.rglob("checkpoints/checkpoint_*.pt"):
            runs.setdefault(checkpoint.parent.parent, []).append(checkpoint)
    if not runs:
        raise FileNotFoundError(f"no BenchMARL checkpoints (checkpoints/checkpoint_*.pt) under {roots}")
    return {run: sorted(found, key=checkpoint_frames) for run, found in sorted(runs.items())}


def against_random(teams: Teams, episodes: int, seed: int, alpha: float = 0.05) -> pd.DataFrame:
    """Each team against a random player in its role (:func:`compare_to_reference`), facing the
    other teams as given ("co-trained") and as random players ("random"), one row each."""
    rows = []
    for role, trained in teams.items():
        others = [team for other, team in teams.items() if other != role]
        facing = {"co-trained": others, "random": random_teams(others, seed + RANDOM_OPPONENTS_SEED_OFFSET)}
        for label, opponents in facing.items():
            comparison = compare_to_reference(trained, random_like, opponents, role, episodes, seed, alpha)
            rows.append({**comparison.to_row(), "opponent": label})
    return pd.DataFrame(rows)


def select_better_than_random(
    candidates: Sequence[Tuple[int, Callable[[], Teams]]], episodes: int, seed: int, alpha: float = 0.05
) -> Tuple[int, pd.DataFrame]:
    """The frames of the latest of ``candidates`` ((frames, loader of its teams), oldest first) at
    which every team beats random players (:func:`against_random`), and the table of every
    candidate tried, latest first; :class:`NoCheckpointBetterThanRandom` when none passes."""
    tables = []
    latest_first = list(reversed(candidates))
    for frames, load_teams in tqdm(latest_first, desc="checkpoints, latest first"):
        table = against_random(load_teams(), episodes, seed, alpha).assign(frames=frames)
        tables.append(table)
        if table["rejected"].all():
            return frames, pd.concat(tables, ignore_index=True)
    raise NoCheckpointBetterThanRandom(
        f"no checkpoint has every team better than random (frames tried, latest first: {[f for f, _ in latest_first]})",
        pd.concat(tables, ignore_index=True),
    )


def write_selection(table: pd.DataFrame, folder: Path) -> None:
    """selection.csv, and selection.png: per team and opponent, the win rate against random players
    over the checkpoints' frames (95% Wilson band; filled markers where H0 is rejected)."""
    table.to_csv(folder / "selection.csv", index=False)
    figure = Figure(figsize=(7, 4))
    ax = figure.subplots()
    for (role, opponent), tests in table.sort_values("frames").groupby(["role", "opponent"], sort=False):
        line, = ax.plot(tests["frames"], tests["win_rate"], label=f"{role}s, facing {opponent} teams")
        ax.fill_between(tests["frames"], tests["ci_low"], tests["ci_high"], color=line.get_color(), alpha=0.15)
        rejected = tests[tests["rejected"]]
        ax.scatter(rejected["frames"], rejected["win_rate"], color=line.get_color(), zorder=3)
    ax.axhline(0.5, color="grey", linestyle="--", linewidth=1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("frames trained (checkpoint)")
    ax.set_ylabel("win rate against random players")
    ax.set_title("checkpoint selection (filled: better than random, one-sided p < alpha)", fontsize=9)
    ax.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(folder / "selection.png", dpi=120)


def checkpoint_teams(checkpoint: Path, scratch: Path) -> Teams:
    """Every team of a checkpoint by role, reloaded through exported policy files."""
    files = export_group_policies(reload_experiment_from_file(str(checkpoint)), scratch / checkpoint.stem)
    policies = [load_group_policy(path, scratch=scratch) for path in files.values()]
    roles = {group: role for role, group in game_roles(policies[0]).items()}
    return {roles[policy.group]: policy for policy in policies}


def export_runs(
    roots: List[Path],
    out: Path,
    select: str = "latest",
    validation_episodes: int = VALIDATION["validation_episodes"],
    validation_seed: int = VALIDATION["validation_seed"],
    alpha: float = VALIDATION["alpha"],
    scratch: Path = SCRATCH,
) -> Dict[Path, Dict[str, Path]]:
    """Exports the selected checkpoint of every run; with ``better-than-random``, every run is
    tried before the runs with no passing checkpoint are one error (each with its selection.csv
    in its run folder), so the others are exported."""
    if select not in SELECTIONS:
        raise ValueError(f"select must be one of {SELECTIONS}, got {select!r}")
    written, failures = {}, []
    for run, checkpoints in run_checkpoints(roots).items():
        table = None
        if select == "better-than-random":
            by_frames = {checkpoint_frames(checkpoint): checkpoint for checkpoint in checkpoints}
            candidates = [(frames, lambda c=c: checkpoint_teams(c, scratch / run.name)) for frames, c in by_frames.items()]
            try:
                frames, table = select_better_than_random(candidates, validation_episodes, validation_seed, alpha)
            except NoCheckpointBetterThanRandom as error:
                write_selection(error.table, run)
                failures.append((f"run {run}: {error}; every test is in {run / 'selection.csv'}", error.table.assign(run=str(run))))
                continue
            checkpoint = by_frames[frames]
        else:
            checkpoint = checkpoints[-1]
        experiment = reload_experiment_from_file(str(checkpoint))
        algorithm = type(experiment.algorithm_config).__name__.removesuffix("Config").lower()
        folder = out / algorithm / model_name(experiment.model_config)
        written[checkpoint] = export_group_policies(experiment, folder)
        if table is not None:
            write_selection(table, folder)
            (folder / "selection.json").write_text(
                json.dumps(
                    {
                        "run": str(run),
                        "select": select,
                        "selected_frames": experiment.total_frames,
                        "checkpoints_frames": [checkpoint_frames(c) for c in checkpoints],
                        "validation_episodes": validation_episodes,
                        "validation_seed": validation_seed,
                        "alpha": alpha,
                        "versions": package_versions(),
                    },
                    indent=2,
                )
            )
        print(f"{checkpoint} ({experiment.total_frames} frames) -> {folder}")
    if failures:
        messages, tables = zip(*failures)
        raise NoCheckpointBetterThanRandom("\n".join(messages), pd.concat(tables, ignore_index=True))
    return written


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="hydra run or multirun folders")
    parser.add_argument("--out", type=Path, default=Path("policies"))
    parser.add_argument("--select", choices=SELECTIONS, default="latest", help="which checkpoint of each run")
    parser.add_argument("--validation-episodes", type=int, help=f"default {VALIDATION['validation_episodes']}")
    parser.add_argument("--validation-seed", type=int, help=f"default {VALIDATION['validation_seed']}")
    parser.add_argument("--alpha", type=float, help=f"default {VALIDATION['alpha']}")
    args = parser.parse_args()
    given = {name: getattr(args, name) for name in VALIDATION if getattr(args, name) is not None}
    if given and args.select != "better-than-random":
        parser.error(f"{sorted(given)} only apply to --select better-than-random (got --select {args.select})")
    export_runs(args.runs, args.out, args.select, **given)


if __name__ == "__main__":
    main()
