"""Does collecting a batch as 60 environments x 100 steps instead of BenchMARL's 10 x 600 change
learning? Two short MAPPO runs on gaingain/simple_tag_3v3, same seed and frames, one per shape.

    python bench/collection_shape.py --iterations 8 --model mlp [--threads 2]

Both shapes collect 6000 frames per iteration, and since an episode lasts 100 steps both hold
60 whole episodes played by the same policy: the data have the same distribution, only the
number of VMAS calls differs (600 steps of 10 environments against 100 of 60). The script
records each team's mean reward per step over every batch and the seconds of each iteration,
and writes results/bench/collection_shape.csv, .json (command, seed, versions) and .png (an
existing result is kept unless --overwrite).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd
import torch
from benchmarl.algorithms import MappoConfig
from benchmarl.environments import task_config_registry
from benchmarl.experiment import Callback, Experiment, ExperimentConfig
from matplotlib.figure import Figure

from benchmarl_gaingain.output_files import atomic_path, claim_output_dir, int_at_least, write_json
from benchmarl_gaingain.versions import package_versions
from train_throughput import MODELS

TASK = "gaingain/simple_tag_3v3"
SHAPES = (10, 60)  # environments per worker at 6000 frames per batch: 600 and 100 steps
OUT = Path("results/bench")
FILES = ["collection_shape.csv", "collection_shape.json", "collection_shape.png"]


class Curve(Callback):
    """Each team's mean reward per step in every collected batch, and the time of collection."""

    def __init__(self, envs: int):
        super().__init__()
        self.envs, self.rows, self.start = envs, [], time.perf_counter()

    def on_batch_collected(self, batch):
        row = {"envs": self.envs, "iteration": len(self.rows), "seconds": time.perf_counter() - self.start}
        for group in self.experiment.group_map:
            row[f"{group} reward per step"] = batch.get(("next", group, "reward")).mean().item()
        self.rows.append(row)


def train(envs: int, args) -> list:
    config = ExperimentConfig.get_from_yaml()
    config.max_n_iters, config.max_n_frames = args.iterations, None
    config.on_policy_n_envs_per_worker = envs
    config.evaluation, config.loggers, config.create_json = False, [], False
    config.checkpoint_interval, config.checkpoint_at_end = 0, False
    config.save_folder = tempfile.mkdtemp(prefix="gaingain_shape_")
    curve = Curve(envs)
    Experiment(
        task=task_config_registry[TASK].get_task(),
        algorithm_config=MappoConfig.get_from_yaml(),
        model_config=MODELS[args.model](),
        critic_model_config=MODELS["mlp"](),
        seed=args.seed,
        config=config,
        callbacks=[curve],
    ).run()
    return curve.rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int_at_least(1), default=8)
    parser.add_argument("--model", default="mlp", choices=list(MODELS))
    parser.add_argument("--threads", type=int_at_least(1), default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--overwrite", action="store_true")
    args = parser.parse_args()
    claim_output_dir(OUT, args.overwrite, FILES)
    torch.set_num_threads(args.threads)

    table = pd.DataFrame([row for envs in SHAPES for row in train(envs, args)])
    print(table.to_string(index=False))
    with atomic_path(OUT / FILES[0]) as temporary:
        table.to_csv(temporary, index=False)
    reward_columns = [c for c in table.columns if c.endswith("reward per step")]
    figure = Figure(figsize=(5 * len(reward_columns), 3.5), layout="constrained")
    for ax, column in zip(figure.subplots(1, len(reward_columns), squeeze=False)[0], reward_columns):
        for envs, rows in table.groupby("envs"):
            ax.plot(rows["iteration"] * 6000, rows[column], marker="o", label=f"{envs} envs x {6000 // envs} steps")
        ax.set(xlabel="frames", ylabel=column, title=f"{TASK}, MAPPO, {args.model}, seed {args.seed}")
        ax.legend()
    with atomic_path(OUT / FILES[2]) as temporary:
        figure.savefig(temporary, dpi=120)
    seconds = table.groupby("envs")["seconds"].max() / args.iterations
    write_json(
        OUT / FILES[1],
        {
            "command": " ".join(["python", *sys.argv]),
            "task": TASK,
            "model": args.model,
            "seed": args.seed,
            "threads": args.threads,
            "frames_per_iteration": 6000,
            "seconds_per_iteration": {f"{envs} envs": float(value) for envs, value in seconds.items()},
            "versions": package_versions(),
        },
    )


if __name__ == "__main__":
    main()
