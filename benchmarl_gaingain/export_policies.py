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

Before anything is written, every run's folder is known and checked: the runs of one export must
be of one task (the folders do not name it: export each task with its own ``--out``), no two runs
may share a folder, and a folder that holds files already is refused unless ``--overwrite`` is
given and the run replaces every one of them, so that a folder never mixes two runs. A run's files
are written to temporaries and renamed together. A file in ``checkpoints/`` that BenchMARL did not
name ``checkpoint_<frames>.pt`` (``checkpoint_best.pt``), and a checkpoint that cannot be read
(truncated), are errors naming the file.
"""

from __future__ import annotations

import argparse
import re
import tempfile
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import pandas as pd
from benchmarl.experiment import Experiment
from matplotlib.figure import Figure
from tqdm import tqdm

from benchmarl_gaingain.evaluation import compare_to_reference, game_roles, RANDOM_OPPONENTS_SEED_OFFSET
from benchmarl_gaingain.output_files import atomic_paths, int_at_least, OutputExistsError, write_json
from benchmarl_gaingain.policy_io import (
    algorithm_name,
    architecture_name,
    export_group_policies,
    load_group_policy,
    LoadedPolicy,
    random_like,
    random_teams,
    read_checkpoint,
    reload_checkpoint,
    task_name,
)
from benchmarl_gaingain.versions import package_versions

SELECTIONS = ("latest", "better-than-random")
# better-than-random's validation games and test level, by export_runs' argument names
VALIDATION = {"validation_episodes": 200, "validation_seed": 1000, "alpha": 0.05}
SELECTION_FILES = ("selection.csv", "selection.png", "selection.json")
# The names BenchMARL gives its checkpoints; the frames order them.
CHECKPOINT_NAME = re.compile(r"checkpoint_(\d+)\.pt")
Teams = Dict[str, LoadedPolicy]  # role -> the policy playing it


class NoCheckpointBetterThanRandom(ValueError):
    """No checkpoint of a run passed; ``table`` holds every test of every checkpoint tried."""

    def __init__(self, message: str, table: pd.DataFrame):
        super().__init__(message)
        self.table = table


def checkpoint_frames(checkpoint: Path) -> int:
    return int(CHECKPOINT_NAME.fullmatch(checkpoint.name).group(1))


def run_checkpoints(roots: List[Path]) -> Dict[Path, List[Path]]:
    """Every run folder below ``roots`` -> its checkpoints, oldest first. A file of another name
    among them (``checkpoint_best.pt``) is refused: its frames are unknown."""
    runs: Dict[Path, List[Path]] = {}
    for root in roots:
        if not root.exists():
            raise FileNotFoundError(f"run folder {root} does not exist")
        for checkpoint in root.rglob("checkpoints/checkpoint_*.pt"):
            if not CHECKPOINT_NAME.fullmatch(checkpoint.name):
                raise ValueError(
                    f"{checkpoint} is not named as BenchMARL names its checkpoints, checkpoint_<frames>.pt, "
                    f"by which export_policies orders a run's checkpoints; move it out of {checkpoint.parent}"
                )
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


def write_selection_files(table: pd.DataFrame, csv: Path, png: Path) -> None:
    """The table as csv, and its plot as png: per team and opponent, the win rate against random
    players over the checkpoints' frames (95% Wilson band; filled markers where H0 is rejected)."""
    table.to_csv(csv, index=False)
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
    figure.savefig(png, dpi=120, format="png")


def write_selection(table: pd.DataFrame, folder: Path) -> None:
    """selection.csv and selection.png (:func:`write_selection_files`) in ``folder``, together."""
    with atomic_paths(folder / name for name in SELECTION_FILES[:2]) as (csv, png):
        write_selection_files(table, csv, png)


def checkpoint_teams(checkpoint: Path) -> Teams:
    """Every team of a checkpoint by role, reloaded through exported policy files (in a
    temporary folder, removed once they are loaded)."""
    with tempfile.TemporaryDirectory(prefix="benchmarl_gaingain_selection_") as folder:
        files = export_group_policies(reload_checkpoint(checkpoint), Path(folder))
        policies = [load_group_policy(path) for path in files.values()]
    roles = {group: role for role, group in game_roles(policies[0]).items()}
    return {roles[policy.group]: policy for policy in policies}


def policy_folder(out: Path, experiment: Experiment) -> Path:
    architecture = architecture_name(experiment.model_config, experiment.task.config, list(experiment.group_map))
    return out / algorithm_name(experiment.algorithm_config) / architecture


def plan_exports(runs: Dict[Path, List[Path]], out: Path, select: str, overwrite: bool) -> Dict[Path, Path]:
    """Every run -> the folder its policies go to, once every checkpoint it may export reads as
    one and nothing that the export would write collides; it writes nothing. Refused with an error naming the runs
    and the folder: runs of different tasks (the <algorithm>/<architecture> folders do not name
    the task), two runs with one folder, and a folder that holds files already, unless
    ``overwrite`` and the run replaces every one of them (no folder mixes two runs' files)."""
    folders, tasks, names = {}, {}, {}
    for run, checkpoints in runs.items():
        if select == "better-than-random":  # it may try any of them; the latest is read by its reload
            for checkpoint in checkpoints[:-1]:
                read_checkpoint(checkpoint)
        experiment = reload_checkpoint(checkpoints[-1])
        folders[run] = policy_folder(out, experiment)
        tasks.setdefault(task_name(experiment), []).append(run)
        names[run] = [f"{group}.pt" for group in experiment.group_map]
        names[run] += list(SELECTION_FILES) if select == "better-than-random" else []
    if len(tasks) > 1:
        listed = "; ".join(f"{task}: {', '.join(map(str, task_runs))}" for task, task_runs in tasks.items())
        raise ValueError(
            f"these runs are of different tasks ({listed}), and the folders below {out} do not name "
            "the task: export each task with its own --out"
        )
    by_folder: Dict[Path, List[Path]] = {}
    for run, folder in folders.items():
        by_folder.setdefault(folder, []).append(run)
    for folder, folder_runs in by_folder.items():
        if len(folder_runs) > 1:
            raise ValueError(
                f"runs {' and '.join(map(str, folder_runs))} would all export to {folder} (the same algorithm "
                "and architecture): export them with different --out folders"
            )
    for run, folder in folders.items():
        check_policy_folder(folder, names[run], run, overwrite)
    return folders


def check_policy_folder(folder: Path, names: List[str], run: Path, overwrite: bool) -> None:
    """Refuses (:class:`OutputExistsError`) a ``folder`` that holds anything, unless
    ``overwrite`` and the files ``names`` that ``run`` writes replace all of it."""
    if folder.exists() and not folder.is_dir():
        raise NotADirectoryError(f"output folder {folder} exists and is not a folder")
    present = sorted(path.name for path in folder.iterdir()) if folder.is_dir() else []
    if present and not overwrite:
        raise OutputExistsError(
            f"output folder {folder} of run {run} already holds {', '.join(present)}; pass --overwrite to "
            "replace them, or choose another --out"
        )
    left = [name for name in present if name not in names]
    if left:
        raise OutputExistsError(
            f"output folder {folder} holds {', '.join(left)}, which exporting run {run} would not replace "
            f"(it writes {', '.join(names)}): remove them or choose another --out, so that the folder holds "
            "one run's files"
        )


def export_runs(
    roots: List[Path],
    out: Path,
    select: str = "latest",
    validation_episodes: int = VALIDATION["validation_episodes"],
    validation_seed: int = VALIDATION["validation_seed"],
    alpha: float = VALIDATION["alpha"],
    overwrite: bool = False,
) -> Dict[Path, Dict[str, Path]]:
    """Exports the selected checkpoint of every run into its folder of :func:`plan_exports`;
    with ``better-than-random``, every run is tried before the runs with no passing checkpoint
    are one error (each with its selection.csv in its run folder), so the others are exported."""
    if select not in SELECTIONS:
        raise ValueError(f"select must be one of {SELECTIONS}, got {select!r}")
    runs = run_checkpoints(roots)
    folders = plan_exports(runs, out, select, overwrite)
    written, failures = {}, []
    for run, checkpoints in runs.items():
        table = None
        if select == "better-than-random":
            by_frames = {checkpoint_frames(checkpoint): checkpoint for checkpoint in checkpoints}
            candidates = [(frames, lambda c=c: checkpoint_teams(c)) for frames, c in by_frames.items()]
            try:
                frames, table = select_better_than_random(candidates, validation_episodes, validation_seed, alpha)
            except NoCheckpointBetterThanRandom as error:
                write_selection(error.table, run)
                failures.append((f"run {run}: {error}; every test is in {run / 'selection.csv'}", error.table.assign(run=str(run))))
                continue
            checkpoint = by_frames[frames]
        else:
            checkpoint = checkpoints[-1]
        experiment = reload_checkpoint(checkpoint)
        folder = folders[run]
        summary = {
            "run": str(run),
            "select": select,
            "selected_frames": experiment.total_frames,
            "checkpoints_frames": [checkpoint_frames(c) for c in checkpoints],
            "validation_episodes": validation_episodes,
            "validation_seed": validation_seed,
            "alpha": alpha,
            "versions": package_versions(),
        }
        written[checkpoint] = write_export(experiment, folder, table, summary)
        print(f"{checkpoint} ({experiment.total_frames} frames) -> {folder}")
    if failures:
        messages, tables = zip(*failures)
        raise NoCheckpointBetterThanRandom("\n".join(messages), pd.concat(tables, ignore_index=True))
    return written


def write_export(experiment: Experiment, folder: Path, table: Optional[pd.DataFrame], summary: dict) -> Dict[str, Path]:
    """The group policies of ``experiment`` in ``folder`` and, when a selection chose the
    checkpoint (``table``), its selection files: all written to temporaries, renamed together."""
    selection = [folder / name for name in SELECTION_FILES] if table is not None else []
    with atomic_paths(selection) as temporaries:
        if table is not None:
            csv, png, json_file = temporaries
            write_selection_files(table, csv, png)
            write_json(json_file, summary)
        return export_group_policies(experiment, folder)


def significance_level(text: str) -> float:
    """An argparse type: a significance level, strictly between 0 and 1."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0 < value < 1:
        raise argparse.ArgumentTypeError(f"{value}: expected a significance level strictly between 0 and 1")
    return value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="hydra run or multirun folders")
    parser.add_argument("--out", type=Path, default=Path("policies"))
    parser.add_argument("--select", choices=SELECTIONS, default="latest", help="which checkpoint of each run")
    parser.add_argument(
        "--validation-episodes", type=int_at_least(1), help=f"default {VALIDATION['validation_episodes']}"
    )
    parser.add_argument("--validation-seed", type=int_at_least(0), help=f"default {VALIDATION['validation_seed']}")
    parser.add_argument("--alpha", type=significance_level, help=f"default {VALIDATION['alpha']}")
    parser.add_argument("--overwrite", action="store_true", help="replace the policies of an earlier export")
    args = parser.parse_args()
    given = {name: getattr(args, name) for name in VALIDATION if getattr(args, name) is not None}
    if given and args.select != "better-than-random":
        parser.error(f"{sorted(given)} only apply to --select better-than-random (got --select {args.select})")
    export_runs(args.runs, args.out, args.select, overwrite=args.overwrite, **given)


if __name__ == "__main__":
    main()
