"""Seconds per MAPPO training iteration on vmas/simple_tag, per actor model, in one run.

    OMP_NUM_THREADS=1 python bench/train_throughput.py --iterations 3

Runs the models one after another (never two at once: they would slow each other), with
BenchMARL's default experiment settings (6000 frames per iteration) unless told otherwise,
drops the first iteration (warm-up, and compilation for attention_gain_compiled), and prints seconds per iteration and the ratio to MLP.
Writes results/bench/train_throughput.json with the command, versions and timings.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import torch
from benchmarl.algorithms import MappoConfig
from benchmarl.environments import VmasTask
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.experiment.callback import Callback
from benchmarl.models import GnnConfig, MlpConfig

from benchmarl_gaingain.models import AttentionGainConfig
from benchmarl_gaingain.versions import package_versions

def compiled_attention_gain() -> AttentionGainConfig:
    config = AttentionGainConfig.get_from_yaml()
    config.compile = True
    return config


MODELS = {
    "mlp": MlpConfig.get_from_yaml,
    "attention_gain": AttentionGainConfig.get_from_yaml,
    "attention_gain_compiled": compiled_attention_gain,
    "gnn": GnnConfig.get_from_yaml,
}


class IterationTimer(Callback):
    def __init__(self):
        super().__init__()
        self.stamps = []

    def on_batch_collected(self, batch):
        self.stamps.append(time.perf_counter())


def seconds_per_iteration(model_name: str, iterations: int, frames: int, seed: int) -> list:
    config = ExperimentConfig.get_from_yaml()
    config.max_n_iters = iterations + 1
    config.max_n_frames = None
    config.on_policy_collected_frames_per_batch = frames
    config.evaluation = False
    config.loggers = []
    config.checkpoint_interval = 0
    config.checkpoint_at_end = False
    config.create_json = False
    config.save_folder = tempfile.mkdtemp(prefix="gaingain_bench_")
    timer = IterationTimer()
    experiment = Experiment(
        task=VmasTask.SIMPLE_TAG.get_from_yaml(),
        algorithm_config=MappoConfig.get_from_yaml(),
        model_config=MODELS[model_name](),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=seed,
        config=config,
        callbacks=[timer],
    )
    experiment.run()
    end = time.perf_counter()
    stamps = timer.stamps[1:] + [end]  # iteration i runs from one collection to the next
    return [b - a for a, b in zip(stamps[:-1], stamps[1:])]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=3, help="timed iterations per model")
    parser.add_argument("--frames", type=int, default=6000, help="frames collected per iteration")
    parser.add_argument("--models", nargs="+", default=list(MODELS), choices=list(MODELS))
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)

    timings = {}
    for name in args.models:
        timings[name] = seconds_per_iteration(name, args.iterations, args.frames, args.seed)
        print(f"{name:>15}: {sum(timings[name]) / len(timings[name]):6.2f} s/iteration", flush=True)
    summary = {name: sum(t) / len(t) for name, t in timings.items()}
    if "mlp" in summary:
        for name, value in summary.items():
            print(f"{name:>15}: {value / summary['mlp']:.2f}x MLP")
    out = Path("results/bench/train_throughput.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(
        json.dumps(
            {
                "command": " ".join(["python", *sys.argv]),
                "seed": args.seed,
                "frames_per_iteration": args.frames,
                "seconds_per_iteration": summary,
                "ratio_to_mlp": {n: v / summary["mlp"] for n, v in summary.items()} if "mlp" in summary else None,
                "all_iterations": timings,
                "versions": package_versions(),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
