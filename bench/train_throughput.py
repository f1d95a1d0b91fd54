"""Seconds per BenchMARL training iteration, per actor model, split into collection and each
group's training, in one run.

    OMP_NUM_THREADS=1 python bench/train_throughput.py --task gaingain/simple_tag_3v3 --iterations 2
    python bench/train_throughput.py --task vmas/simple_tag --algorithm maddpg
    python bench/train_throughput.py --envs 60 --threads 2          # 60 envs x 100 steps, 2 threads
    python bench/train_throughput.py --device cuda --iterations 1   # on a GPU; skips without one

The actors run one after another (never two at once: they would slow each other), each with
the critic BenchMARL's algorithm builds from the MLP [256, 256, 256] and BenchMARL's default
experiment (6000 frames per MAPPO iteration, 45 epochs x 15 minibatches per group) unless told
otherwise. ``--envs`` sets the environments per worker at the same frames per batch (so fewer
steps each). The first iteration is a warm-up and is not timed.

This machine's speed drifts by tens of percent within minutes, so ``--rounds N`` times the
actors N times over in turn (mlp, ours, gnn, mlp, ours, gnn, ...), and the ratio to the MLP is
taken within each round, against the MLP timed minutes away rather than an hour away; the
table gives the median over rounds. Prints, per actor, seconds of collection and of each
group's training per iteration, the total and the ratio to the MLP, and writes them to
results/bench/<name>.json (command, seed, settings, versions, every round; an existing file is
kept unless --overwrite).
"""

from __future__ import annotations

import argparse
import importlib.resources
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd
import torch
from benchmarl.algorithms import MaddpgConfig, MappoConfig
from benchmarl.environments import task_config_registry
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.experiment.callback import Callback
from benchmarl.models import MlpConfig

from benchmarl_gaingain.models import AttentionGainConfig
from benchmarl_gaingain.models.radius_gnn import RadiusGnnConfig
from benchmarl_gaingain.output_files import claim_output_dir, int_at_least, write_json
from benchmarl_gaingain.versions import package_versions

LAYERS = importlib.resources.files("benchmarl_gaingain.conf") / "model" / "layers"
# The sweep's architectures (conf/sweep/simple_tag_3v3.yaml).
MODELS = {
    "mlp": lambda: MlpConfig.get_from_yaml(str(LAYERS / "mlp_3x256.yaml")),
    "attention_gain": AttentionGainConfig.get_from_yaml,
    "radius_gnn": RadiusGnnConfig.get_from_yaml,
}
ALGORITHMS = {"mappo": MappoConfig, "maddpg": MaddpgConfig}
OUT = Path("results/bench")


class StageTimer(Callback):
    """Time stamps at the end of each collection and of each group's training."""

    def __init__(self):
        super().__init__()
        self.stamps = []  # (stage, time)

    def on_batch_collected(self, batch):
        self.stamps.append(("collect", time.perf_counter()))

    def on_train_end(self, training_td, group: str):
        self.stamps.append((f"train {group}", time.perf_counter()))

    def iterations(self, start: float) -> list:
        """Seconds per stage for each iteration: a stage lasts from the previous stamp to its own."""
        rows, previous = [], start
        for stage, stamp in self.stamps:
            if stage == "collect":
                rows.append({})
            rows[-1][stage] = stamp - previous
            previous = stamp
        return rows


def time_actor(model: str, args) -> dict:
    config = ExperimentConfig.get_from_yaml()
    config.max_n_iters = args.iterations + 1  # + the warm-up iteration
    config.max_n_frames = None
    if args.envs is not None:
        config.on_policy_n_envs_per_worker = config.off_policy_n_envs_per_worker = args.envs
    config.evaluation = False
    config.loggers = []
    config.checkpoint_interval = 0
    config.checkpoint_at_end = False
    config.create_json = False
    config.sampling_device = config.train_device = config.buffer_device = args.device
    config.save_folder = tempfile.mkdtemp(prefix="gaingain_bench_")
    timer = StageTimer()
    experiment = Experiment(
        task=task_config_registry[args.task].get_task(),
        algorithm_config=ALGORITHMS[args.algorithm].get_from_yaml(),
        model_config=MODELS[model](),
        critic_model_config=MODELS["mlp"](),
        seed=args.seed,
        config=config,
        callbacks=[timer],
    )
    parameters = sum(p.numel() for policy in experiment.group_policies.values() for p in policy.parameters())
    start = time.perf_counter()
    experiment.run()
    timed = pd.DataFrame(timer.iterations(start)[1:])  # drop the warm-up iteration
    frames = config.collected_frames_per_batch(experiment.on_policy)
    envs = config.on_policy_n_envs_per_worker if experiment.on_policy else config.off_policy_n_envs_per_worker
    return {
        "actor": model,
        "actor parameters (all groups)": parameters,
        **timed.mean().round(2).to_dict(),
        "total": round(float(timed.sum(axis=1).mean()), 2),
        "envs x steps": f"{envs} x {frames // envs}",
        "iterations": timed.to_dict("records"),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="gaingain/simple_tag_3v3", help="a BenchMARL task name (vmas/simple_tag, gaingain/...)")
    parser.add_argument("--algorithm", default="mappo", choices=list(ALGORITHMS))
    parser.add_argument("--models", nargs="+", default=list(MODELS), choices=list(MODELS))
    parser.add_argument("--iterations", type=int_at_least(1), default=2, help="timed iterations per actor, after one warm-up")
    parser.add_argument("--envs", type=int_at_least(1), default=None, help="environments per worker (BenchMARL's default: 10), same frames per batch")
    parser.add_argument("--threads", type=int_at_least(1), default=1, help="torch threads")
    parser.add_argument("--device", default="cpu", help="sampling and training device, e.g. cuda")
    parser.add_argument("--rounds", type=int_at_least(1), default=1, help="times over every actor in turn; ratios within each round")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--name", default=None, help="output file name under results/bench/ (default from the settings)")
    parser.add_argument("--overwrite", action="store_true", help="replace an earlier result of the same name")
    args = parser.parse_args()
    if args.task not in task_config_registry:
        parser.error(f"--task {args.task!r} is not a BenchMARL task; e.g. vmas/simple_tag or gaingain/simple_tag_3v3")
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print(f"--device {args.device}: no CUDA device on this machine; skipped")
        return
    name = args.name or "train_throughput_{}_{}_{}envs_{}threads_{}".format(
        args.task.replace("/", "_"), args.algorithm, args.envs or "default", args.threads, args.device
    )
    claim_output_dir(OUT, args.overwrite, [f"{name}.json"])
    torch.set_num_threads(args.threads)

    rows = []
    for round_index in range(args.rounds):
        for model in args.models:
            rows.append({"round": round_index, **time_actor(model, args)})
            print(f"round {round_index}, {model}: {rows[-1]['total']:.1f} s per iteration", flush=True)
    rounds = pd.DataFrame(rows).drop(columns="iterations")
    if "mlp" in args.models:
        mlp_total = rounds[rounds["actor"] == "mlp"].set_index("round")["total"]
        rounds["ratio to mlp"] = (rounds["total"] / rounds["round"].map(mlp_total)).round(2)
    table = rounds.drop(columns="round").groupby(["actor", "envs x steps"], sort=False).median().round(2).reset_index()
    print(f"\n{args.task}, {args.algorithm}, {args.threads} thread(s), {args.device}; seconds per iteration, "
          f"median of {args.rounds} round(s)")
    print(table.to_string(index=False))
    write_json(
        OUT / f"{name}.json",
        {
            "command": " ".join(["python", *sys.argv]),
            "task": args.task,
            "algorithm": args.algorithm,
            "seed": args.seed,
            "threads": args.threads,
            "device": args.device,
            "rounds": args.rounds,
            "table": table.to_dict("records"),
            "per_round": rounds.to_dict("records"),
            "per_iteration": [{"round": row["round"], "actor": row["actor"], "iterations": row["iterations"]} for row in rows],
            "versions": package_versions(),
        },
    )


if __name__ == "__main__":
    main()
