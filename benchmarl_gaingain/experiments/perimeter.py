"""Every team of the perimeter-defence game trained with MAPPO, for each architecture.

    OMP_NUM_THREADS=1 python -m benchmarl_gaingain.experiments.perimeter [--quick] \\
        [--iterations N] [--frames-per-iteration F] [--episodes E] [--seed S] [--overwrite]

For each architecture in {attention_gain (ours, ``token_layout=perimeter_defence``), radius_gnn
(the GNN baseline, graph by radius over the own positions [2, 4]), mlp (BenchMARL's MLP
[256, 256, 256], ``layers/mlp_3x256``)}, one BenchMARL Experiment (csv logger) trains all teams
of ``gaingain/perimeter_defence`` (default yaml: attackers, defenders, patrollers, scouts) with
MAPPO: each team is a group with its own reward, policy and MLP critic. Every collected batch
holds one whole episode per environment (frames per iteration = environments x max_steps); its
per-team returns and breaches per episode are the training curve. Each team's policy is then
exported to ``policies/perimeter/<arch>/<team>.pt`` (``policy_io.export_group_policies``), and
the exported files, reloaded, play E evaluation episodes (one batched rollout, deterministic
actions, the same seed for every architecture, hence the same initial conditions and respawn
draws): breaches, interceptions and detections per episode and every team's return, with 95%
Student-t intervals over episodes, and the breach rate, the share of resolved attacks (breaches
+ interceptions) that end in a breach, with a 95% Wilson interval over the attacks pooled
(attacks within one episode are not independent, so this interval is optimistic).

Writes ``results/perimeter/{training.csv, evaluation.csv, summary.json, returns.png,
breach_rate.png}`` (command, seed, settings, package versions in the json) and BenchMARL's csv
logs under ``results/perimeter/benchmarl/<arch>/``.

Budget. The full setting is 30 iterations of 2000 frames (60k frames per architecture, 20 envs
x 100 steps, 4 PPO epochs of minibatches of 500). On the project's 2-core CPU, shared with a
training job, one iteration took 18.7 s with attention_gain, 7.3 s with radius_gnn and 4.7 s
with the MLP: about 9.5, 3.7 and 2.4 minutes of training, plus under a minute of evaluation each.
``--quick`` (2 iterations of 500 frames, 50-step episodes, 20 evaluation episodes; under 3
minutes in all) writes under ``results/perimeter/quick/`` and ``policies/perimeter/quick/``.
Files of an earlier run (results and policy files) are replaced only with ``--overwrite``.
The paired tests of the exported policies: ``python eval/paired_test.py --all policies/perimeter``.
"""

from __future__ import annotations

import argparse
import importlib.resources
import shlex
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Dict, List, Sequence, Tuple

import numpy as np
import pandas as pd
from benchmarl.algorithms import MappoConfig
from benchmarl.environments import task_config_registry
from benchmarl.experiment import Callback, Experiment, ExperimentConfig
from benchmarl.models import MlpConfig
from matplotlib.figure import Figure
from tensordict import TensorDictBase

from benchmarl_gaingain.evaluation import episode_metrics, rollout
from benchmarl_gaingain.models import AttentionGainConfig
from benchmarl_gaingain.models.radius_gnn import RadiusGnnConfig
from benchmarl_gaingain.output_files import atomic_path, claim_output_dir, int_at_least, OutputExistsError, write_json
from benchmarl_gaingain.policy_io import export_group_policies, load_group_policy
from benchmarl_gaingain.stats import confidence_interval, wilson_interval
from benchmarl_gaingain.tasks.perimeter_defence import roles_of, TASK_NAME
from benchmarl_gaingain.versions import package_versions

ARCHITECTURES = ("attention_gain", "radius_gnn", "mlp")
MLP_3X256 = importlib.resources.files("benchmarl_gaingain.conf") / "model" / "layers" / "mlp_3x256.yaml"
RESULTS = Path("results/perimeter")
POLICIES = Path("policies/perimeter")
EVENTS = ("breaches", "interceptions", "detections")
# What a run writes into the results folder, besides BenchMARL's logs (new run folders each time).
OUTPUT_FILES = ("training.csv", "evaluation.csv", "summary.json", "returns.png", "breach_rate.png")


@dataclass(frozen=True)
class Settings:
    iterations: int = 30
    envs: int = 20  # frames per iteration = envs * max_steps: one whole episode per env
    max_steps: int = 100
    epochs: int = 4  # PPO passes over each iteration's frames
    minibatch_size: int = 500
    lr: float = 5e-4  # the same for every architecture
    evaluation_episodes: int = 200
    seed: int = 0

    @property
    def frames_per_iteration(self) -> int:
        return self.envs * self.max_steps


FULL = Settings()
QUICK = Settings(iterations=2, envs=10, max_steps=50, epochs=2, minibatch_size=250, evaluation_episodes=20)


def model_config(architecture: str):
    if architecture == "attention_gain":
        config = AttentionGainConfig.get_from_yaml()
        config.token_layout = "perimeter_defence"  # what auto picks for role-named teams, stated
        return config
    if architecture == "radius_gnn":
        return RadiusGnnConfig.get_from_yaml()
    if architecture == "mlp":
        return MlpConfig.get_from_yaml(str(MLP_3X256))
    raise ValueError(f"architecture {architecture!r}: expected one of {ARCHITECTURES}")


def experiment_config(settings: Settings, folder: Path) -> ExperimentConfig:
    config = ExperimentConfig.get_from_yaml()
    config.max_n_iters = settings.iterations
    config.max_n_frames = None
    config.on_policy_n_envs_per_worker = settings.envs
    config.on_policy_collected_frames_per_batch = settings.frames_per_iteration
    config.on_policy_n_minibatch_iters = settings.epochs
    config.on_policy_minibatch_size = settings.minibatch_size
    config.lr = settings.lr
    config.evaluation = False  # the exported policies are evaluated below, on fixed episodes
    config.loggers = ["csv"]
    config.create_json = False
    config.checkpoint_at_end = False
    folder.mkdir(parents=True, exist_ok=True)
    config.save_folder = str(folder)
    return config


class TrainingCurve(Callback):
    """Per collected batch (one whole episode per env): every team's mean return and the game's
    events per episode, from the same ``evaluation.episode_metrics`` as the evaluation."""

    def __init__(self, architecture: str, task_config: dict, frames_per_iteration: int):
        super().__init__()
        self.architecture = architecture
        self.task_config = task_config
        self.frames_per_iteration = frames_per_iteration
        self.rows: List[dict] = []

    def on_batch_collected(self, batch: TensorDictBase):
        metrics = episode_metrics(batch["next"], self.task_config)
        iteration = len(self.rows)
        self.rows.append(
            {
                "architecture": self.architecture,
                "iteration": iteration,
                "frames": iteration * self.frames_per_iteration,
                **{name: values.double().mean().item() for name, values in metrics.items()},
            }
        )


def breach_rate(breaches: int, interceptions: int) -> Dict[str, float]:
    resolved = breaches + interceptions
    if resolved == 0:
        return {"mean": float("nan"), "ci_low": float("nan"), "ci_high": float("nan"), "n": 0}
    low, high = wilson_interval(breaches, resolved)
    return {"mean": breaches / resolved, "ci_low": float(low), "ci_high": float(high), "n": resolved}


def evaluate(architecture: str, policy_files: Dict[str, Path], task_config: dict, settings: Settings, scratch: Path) -> List[dict]:
    """Rows (architecture, metric, mean, ci_low, ci_high, n) from E episodes of the exported policies."""
    players = [load_group_policy(path, expected_task=TASK_NAME, scratch=scratch) for path in policy_files.values()]
    after_step = rollout(players, settings.evaluation_episodes, settings.seed)
    metrics = {name: values.double().numpy() for name, values in episode_metrics(after_step, task_config).items()}
    rows = []
    for name, values in metrics.items():
        low, high = confidence_interval(values)
        rows.append({"architecture": architecture, "metric": f"{name}_per_episode" if name in EVENTS else name,
                     "mean": float(np.mean(values)), "ci_low": low, "ci_high": high, "n": len(values)})
    rate = breach_rate(int(metrics["breaches"].sum()), int(metrics["interceptions"].sum()))
    rows.append({"architecture": architecture, "metric": "breach_rate", **rate})
    return rows


def training_task(settings: Settings):
    task = task_config_registry[TASK_NAME].get_from_yaml()
    task.config["max_steps"] = settings.max_steps
    return task


def train(architecture: str, settings: Settings, results_dir: Path, policy_dir: Path):
    task = training_task(settings)
    curve = TrainingCurve(architecture, task.config, settings.frames_per_iteration)
    experiment = Experiment(
        task=task,
        algorithm_config=MappoConfig.get_from_yaml(),
        model_config=model_config(architecture),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=settings.seed,
        config=experiment_config(settings, results_dir / "benchmarl" / architecture),
        callbacks=[curve],
    )
    started = time.perf_counter()
    experiment.run()
    seconds = time.perf_counter() - started
    return export_group_policies(experiment, policy_dir / architecture), curve.rows, seconds, dict(task.config)


def _save(figure: Figure, path: Path) -> None:
    with atomic_path(path) as partial:
        figure.savefig(partial, dpi=120)


def plot_returns(training: pd.DataFrame, teams: Sequence[str], path: Path) -> None:
    figure = Figure(figsize=(4.5 * len(teams), 3.8), layout="constrained")
    for ax, team in zip(figure.subplots(1, len(teams), squeeze=False)[0], teams):
        for architecture, rows in training.groupby("architecture", sort=False):
            ax.plot(rows.frames, rows[f"return_{team}"], marker=".", label=architecture)
        ax.set(title=team, xlabel="frames", ylabel="mean episode return (team reward)")
    ax.legend()
    _save(figure, path)


def plot_breaches(training: pd.DataFrame, evaluation: pd.DataFrame, path: Path) -> None:
    figure = Figure(figsize=(10, 3.8), layout="constrained")
    rate_ax, curve_ax = figure.subplots(1, 2)
    rates = evaluation[evaluation.metric == "breach_rate"].reset_index(drop=True)
    errors = [(rates["mean"] - rates.ci_low).clip(lower=0), (rates.ci_high - rates["mean"]).clip(lower=0)]
    positions = range(len(rates))
    rate_ax.bar(positions, rates["mean"].fillna(0), yerr=[e.fillna(0) for e in errors], capsize=4, color="tab:red")
    for x, (rate, attacks) in enumerate(zip(rates["mean"], rates.n)):
        rate_ax.text(x, 0.02, "no attack resolved" if attacks == 0 else f"{attacks:.0f} attacks", ha="center", fontsize=8)
    rate_ax.set_xticks(list(positions), rates.architecture)
    rate_ax.set(ylim=(0, 1), ylabel="breaches / (breaches + interceptions)", title="evaluation: breach rate (95% Wilson)")
    for architecture, rows in training.groupby("architecture", sort=False):
        curve_ax.plot(rows.frames, rows.breaches, marker=".", label=architecture)
    curve_ax.set(xlabel="frames", ylabel="breaches per episode", title="training batches")
    curve_ax.legend()
    _save(figure, path)


def claim_outputs(settings: Settings, results_dir: Path, policy_dir: Path, architectures: Sequence[str], overwrite: bool) -> None:
    """Refuses, before any training, folders that hold files this run would replace (OutputExistsError)."""
    claim_output_dir(results_dir, overwrite, OUTPUT_FILES)
    teams = roles_of(training_task(settings).config)
    for architecture in architectures:
        claim_output_dir(policy_dir / architecture, overwrite, [f"{team}.pt" for team in teams])


def run(settings: Settings, results_dir: Path, policy_dir: Path, command: str, architectures: Sequence[str] = ARCHITECTURES) -> pd.DataFrame:
    training_rows, evaluation_rows, seconds, policies = [], [], {}, {}
    with tempfile.TemporaryDirectory() as scratch:
        for architecture in architectures:
            files, rows, seconds[architecture], task_config = train(architecture, settings, results_dir, policy_dir)
            training_rows += rows
            policies[architecture] = {team: str(path) for team, path in files.items()}
            evaluation_rows += evaluate(architecture, files, task_config, settings, Path(scratch))
    training, evaluation = pd.DataFrame(training_rows), pd.DataFrame(evaluation_rows)
    for table, name in ((training, "training.csv"), (evaluation, "evaluation.csv")):
        with atomic_path(results_dir / name) as partial:
            table.to_csv(partial, index=False)
    teams = list(policies[architectures[0]])
    plot_returns(training, teams, results_dir / "returns.png")
    plot_breaches(training, evaluation, results_dir / "breach_rate.png")
    summary = {
        "command": command,
        "seed": settings.seed,
        "versions": package_versions(),
        "settings": asdict(settings),
        "frames_per_architecture": settings.iterations * settings.frames_per_iteration,
        "task_config": task_config,
        "training_seconds": seconds,
        "policies": policies,
        "evaluation": {
            architecture: {row["metric"]: {k: row[k] for k in ("mean", "ci_low", "ci_high", "n")} for row in rows.to_dict("records")}
            for architecture, rows in evaluation.groupby("architecture", sort=False)
        },
    }
    write_json(results_dir / "summary.json", summary)
    return evaluation


def default_dirs(quick: bool) -> Tuple[Path, Path]:
    """The results and policy folders: --quick's are quick/ subfolders of the full run's."""
    subfolder = "quick" if quick else ""
    return RESULTS / subfolder, POLICIES / subfolder


def main(argv: Sequence[str]) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="small setting, under results/perimeter/quick/")
    parser.add_argument("--iterations", type=int_at_least(1), help="MAPPO iterations (default: the setting's)")
    parser.add_argument("--frames-per-iteration", type=int, help="a multiple of the episode length")
    parser.add_argument("--episodes", type=int_at_least(1), help="evaluation episodes (default: the setting's)")
    parser.add_argument("--seed", type=int, default=FULL.seed)
    parser.add_argument("--results-dir", type=Path, help="default results/perimeter[/quick]")
    parser.add_argument("--policy-dir", type=Path, help="default policies/perimeter[/quick]; <arch>/<team>.pt")
    parser.add_argument("--architectures", nargs="+", choices=ARCHITECTURES, default=list(ARCHITECTURES))
    parser.add_argument("--overwrite", action="store_true", help="replace the results and policies of an earlier run")
    args = parser.parse_args(argv)
    settings = replace(QUICK if args.quick else FULL, seed=args.seed)
    if args.iterations is not None:
        settings = replace(settings, iterations=args.iterations)
    if args.episodes is not None:
        settings = replace(settings, evaluation_episodes=args.episodes)
    if args.frames_per_iteration is not None:
        if args.frames_per_iteration <= 0 or args.frames_per_iteration % settings.max_steps:
            parser.error(
                f"--frames-per-iteration {args.frames_per_iteration}: expected a positive multiple of the "
                f"episode length {settings.max_steps} (every env plays whole episodes)"
            )
        settings = replace(settings, envs=args.frames_per_iteration // settings.max_steps)
    default_results, default_policies = default_dirs(args.quick)
    results_dir, policy_dir = args.results_dir or default_results, args.policy_dir or default_policies
    try:
        claim_outputs(settings, results_dir, policy_dir, args.architectures, args.overwrite)
    except OutputExistsError as error:
        parser.error(str(error))
    command = shlex.join(["python", "-m", __spec__.name, *argv])
    evaluation = run(settings, results_dir, policy_dir, command, args.architectures)
    print(evaluation.to_string(index=False))


if __name__ == "__main__":
    main(sys.argv[1:])
