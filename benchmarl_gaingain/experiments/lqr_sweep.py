"""Short sweeps of ours' MAPPO settings on the LQR game: what ``lqr.SETTINGS`` was chosen from.

    OMP_NUM_THREADS=1 python -m benchmarl_gaingain.experiments.lqr_sweep [--quick] [--game known]
        [--observe-time] [--variants ...] [--episode-budget E] [--out DIR] [--overwrite]

Each variant changes some fields of the full ``lqr.Settings`` and trains ``attention_gain`` for the
same budget of training episodes on one game; the table gives its final cost on the common
evaluation episodes, the gap to the linear reference of its class (the exact optimum of the
time-invariant or time-varying masked gain on the known graph, the proximity oracle otherwise), the best cost along the curve and the seconds per iteration.

Writes ``sweep_<game>[_time].csv`` and ``.json`` (with the curves, the command, the budget and the
package versions) to ``--out``: by default ``results/lqr``, with ``--quick`` ``results/lqr/quick``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path
from typing import Dict, Optional, Sequence

from tqdm import tqdm

from benchmarl_gaingain.experiments import lqr
from benchmarl_gaingain.output_files import claim_output_dir, int_at_least, OutputExistsError, write_json
from benchmarl_gaingain.training_trace import TrainingTrace
from benchmarl_gaingain.versions import package_versions

VARIANTS: Dict[str, dict] = {
    # the settings before this sweep
    "before": dict(lr=5e-3, reward_scale=1.0, scale_mapping="biased_softplus_0.05_0.0001", episodes_per_batch=25),
    "rewards_x1000": dict(lr=5e-3, scale_mapping="biased_softplus_0.05_0.0001"),
    "scale_0.005": dict(lr=5e-3),
    "lr_1e-3": dict(lr=1e-3),
    # larger steps: twice the batch (half the updates) did worse and more epochs slightly better,
    # so the descent may be limited by how far each update moves
    "lr_1e-2": dict(lr=1e-2),
    "lr_2e-2": dict(lr=2e-2),
    "lr_1e-3_batch_50": dict(lr=1e-3, episodes_per_batch=50),
    "batch_50": dict(episodes_per_batch=50),
    "scale_0.001": dict(scale_mapping="biased_softplus_0.001_0.00001"),
    # between 0.005 (chosen) and 0.05 (noise larger than the actions): a likelihood-ratio gradient's
    # signal does not depend on the scale sigma, while the part of its variance that comes from
    # what the exploration does not cause (the critic's error, the initial states' spread) grows as
    # 1 / sigma^2, so a larger scale may give MAPPO a cleaner gradient near the optimum
    "scale_0.01": dict(scale_mapping="biased_softplus_0.01_0.00001"),
    "scale_0.02": dict(scale_mapping="biased_softplus_0.02_0.00001"),
    # ... learned, both shrink back to about 0.006 within 2000 episodes: held there instead
    "fixed_scale_0.01": dict(scale_mapping=lqr.held_scale_mapping(0.01), learn_scale=False),
    "fixed_scale_0.02": dict(scale_mapping=lqr.held_scale_mapping(0.02), learn_scale=False),
    # returns of order 1 instead of -40: on training seed 1 the critic (BenchMARL's tanh MLP, from
    # outputs near 0) explains none of the value targets for its first 8000 episodes, and the
    # policy stalls with it; a target of -40 may saturate its hidden units before it fits anything
    "rewards_x30": dict(reward_scale=30.0),
    "rewards_x100": dict(reward_scale=100.0),
    # ours' last attention layer 64 features wide instead of U X = 1 (lqr.Settings.gain_layer_width;
    # at lr 5e-3 it diverged: results/lqr/ours_known_wide)
    "gain_layer_64_lr_1e-3": dict(gain_layer_width=64, lr=1e-3),
    "gain_layer_64_lr_2e-3": dict(gain_layer_width=64, lr=2e-3),
    # ... and at 5e-3 with only its read-out D_W slowed (lr_schedule.GainReadoutLr): a gain read
    # out of 64 features moves up to 64 times further per Adam step than one of 1 feature
    "gain_layer_64_readout_lr_div8": dict(gain_layer_width=64, gain_readout_lr_fraction=1 / 8),
    "gain_layer_64_readout_lr_div64": dict(gain_layer_width=64, gain_readout_lr_fraction=1 / 64),
    # ... and narrower than 64 at 5e-3: an Adam step moves a gain read out of w features up to w
    # times as far, so a few features may keep MAPPO's step stable and still leave the 1-feature
    # layer's landscape, on which even the exact gradient stalls 29% above the optimum
    "gain_layer_4": dict(gain_layer_width=4),
    "gain_layer_8": dict(gain_layer_width=8),
    # the exploration scale held at its initial 0.005: does a shrinking scale stall PPO's steps?
    "fixed_scale": dict(learn_scale=False),
    # each batch reused for more epochs: with 25 episodes per batch the critic explains 0.8-0.99
    # of the value targets and PPO clips 2-7% of the samples, so the policy moves little per batch
    "epochs_10": dict(epochs=10),
    "epochs_20": dict(epochs=20),
    # GAE's lambda: at 0.95 an agent's advantage at step k sums the TD errors of every later step,
    # so it carries the exploration noise of all N agents over the rest of the episode; at 0 only
    # that of step k. The critic explains 0.86-0.996 of the value targets, so its bias may cost
    # less than that noise (20 epochs fit it best). At 1 the advantage is the Monte-Carlo return
    # minus the critic's value: no bias from the critic's errors.
    "lambda_1": dict(lmbda=1.0),
    "lambda_1_epochs_20": dict(lmbda=1.0, epochs=20),
    "lambda_0.5": dict(lmbda=0.5),
    "lambda_0": dict(lmbda=0.0),
    "lambda_0.5_epochs_20": dict(lmbda=0.5, epochs=20),
    "lambda_0_epochs_20": dict(lmbda=0.0, epochs=20),
    # credit assignment: agent i's reward holds only the cost terms with its own state or action,
    # so its advantage no longer carries the other agents' exploration noise (tasks/lqr_game.py)
    "own_terms": dict(reward_split="own_terms"),
    "own_terms_epochs_20": dict(reward_split="own_terms", epochs=20),
}


def main(argv: Optional[Sequence[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a tiny budget, into results/lqr/quick")
    parser.add_argument("--game", choices=list(lqr.GAMES), default="known")
    parser.add_argument("--observe-time", action="store_true", help="ours observes k / K")
    parser.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS))
    parser.add_argument("--episode-budget", type=int_at_least(1), help="training episodes per variant (default 4000; --quick: 100)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, help="default results/lqr, with --quick results/lqr/quick")
    parser.add_argument("--overwrite", action="store_true", help="replace an earlier sweep of the same game")
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    out = args.out or lqr.default_out(args.quick)
    stem = f"sweep_{args.game}" + ("_time" if args.observe_time else "")
    try:
        claim_output_dir(out, args.overwrite, [f"{stem}.csv", f"{stem}.json"])
    except OutputExistsError as error:
        parser.error(str(error))
    lqr.torch.set_num_threads(1)
    lqr.torch.set_flush_denormal(True)  # see lqr.main
    base = lqr.SETTINGS["quick" if args.quick else "full"]
    budget = args.episode_budget or (base.episode_budget if args.quick else 4000)

    known = lqr.lqr_task("known")
    reference_task = lqr.lqr_task(args.game)
    references = lqr.reference_runs(known, None if args.game == "known" else reference_task, base)
    if args.game == "known":
        reference_name = "time_varying_masked" if args.observe_time else "time_invariant_masked"
    else:
        reference_name = "proximity_oracle"
    reference = references[reference_name]["evaluation"].costs

    rows, curves = [], {}
    for name in tqdm(args.variants, desc="variants"):
        settings = dataclasses.replace(base, episode_budget=budget, **VARIANTS[name])
        task = lqr.lqr_task(args.game, args.observe_time, settings.reward_scale, settings.reward_split)
        started = time.perf_counter()
        run = lqr.run_attention_gain(task, settings, args.seed)
        wall = time.perf_counter() - started
        gap = lqr.paired_gap(run.evaluation.costs, reference)
        rows.append(dict(
            variant=name, **{k: getattr(settings, k) for k in ("lr", "reward_scale", "scale_mapping", "episodes_per_batch",
                                                                "epochs", "minibatches", "lmbda",
                                                                "gain_layer_width", "gain_readout_lr_fraction",
                                                                "learn_scale", "reward_split")},
            episodes=budget, iterations=settings.rl_iterations,
            final_cost=float(run.evaluation.costs.mean()), gap_to_reference=gap["gap"],
            gap_to_reference_se=gap["standard_error"], best_cost_on_curve=min(run.costs),
            edge_density=run.evaluation.edge_density,
            final_exploration_scale=run.details["mean_exploration_scale"][-1],
            final_explained_variance=run.details["explained_variance"][-1],
            final_clip_fraction=run.details["clip_fraction"][-1],
            seconds_per_iteration=wall / settings.rl_iterations,
        ))
        curves[name] = dict(iterations=run.iterations, costs=run.costs,
                            **{key: run.details[key] for key in TrainingTrace.SERIES})
        # after every variant: a stopped sweep keeps what it did
        lqr.write_csv(out / f"{stem}.csv", rows)
        write_json(out / f"{stem}.json", dict(
            command=" ".join(["python -m benchmarl_gaingain.experiments.lqr_sweep", *argv]),
            game=lqr.lqr_task(args.game, args.observe_time).config, reference=reference_name,
            reference_cost=float(reference.mean()), episode_budget=budget, seed=args.seed,
            evaluation_episodes=base.evaluation_episodes, rows=rows, curves=curves, versions=package_versions(),
        ))
    for row in rows:
        print(f"{row['variant']:>22}: {row['final_cost']:.4f} ({100 * row['gap_to_reference']:+.1f}%), "
              f"{row['seconds_per_iteration']:.2f} s/iteration")


if __name__ == "__main__":
    main()
