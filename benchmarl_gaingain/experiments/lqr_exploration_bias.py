"""Does exploring move the optimum? The LQR game's class optima under exploration noise, exactly.

    python -m benchmarl_gaingain.experiments.lqr_exploration_bias [--scales S ...]
        [--policy-class time_invariant_masked] [--out DIR] [--overwrite]

MAPPO improves the expected cost of its *stochastic* policy, u = mean + e with e ~ N(0, s^2) per
agent (s: ours' exploration scale), and is judged on the deterministic policy. If the noise made
other gains optimal, a learner that explores at s would settle that far above the deterministic
class optimum however well it optimised. For linear gains both costs are exact
(``baselines/constrained_lqr.py``, ``action_noise_std``): for each scale s this finds the class
optimum under noise s and reports its deterministic cost against the deterministic optimum, on
the instance the known game plays (``lqr.lqr_task("known")``).

Writes ``exploration_bias.csv``, ``.json`` (the command, the instance's config, the package
versions) and ``.png`` to ``--out`` (default ``results/lqr/exploration_bias``). Seconds; no training.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Optional, Sequence

from matplotlib.figure import Figure
from matplotlib.ticker import NullFormatter

from benchmarl_gaingain.baselines.constrained_lqr import class_optimum, expected_cost_and_gradient, POLICY_CLASSES
from benchmarl_gaingain.experiments import lqr
from benchmarl_gaingain.output_files import (
    atomic_path, claim_output_dir, OutputExistsError, positive_float, write_json
)
from benchmarl_gaingain.versions import package_versions

OUTPUT_FILES = ["exploration_bias.csv", "exploration_bias.json", "exploration_bias.png"]
# ours' initial scale (lqr.Settings.scale_mapping), the held scales tried, and the old 0.05
DEFAULT_SCALES = (0.0025, 0.005, 0.01, 0.02, 0.05)


def bias_rows(instance, policy_class: str, scales: Sequence[float]) -> list:
    """One row per scale: the class optimum under that exploration noise, scored with and
    without the noise, against the deterministic optimum."""
    deterministic = class_optimum(instance, policy_class)
    rows = []
    for scale in scales:
        noisy = class_optimum(instance, policy_class, action_noise_std=scale)
        cost_without_noise = instance.expected_cost(noisy.gains)
        rows.append(dict(
            policy_class=policy_class, exploration_scale=scale,
            optimum_with_noise=noisy.expected_cost,
            its_cost_without_noise=cost_without_noise,
            gap_to_deterministic_optimum=cost_without_noise / deterministic.expected_cost - 1.0,
            deterministic_optimum=deterministic.expected_cost,
            deterministic_optimum_with_noise=expected_cost_and_gradient(instance, deterministic.gains, scale)[0],
            lbfgs_converged=noisy.converged,
        ))
    return rows


def plot(rows: list, path: Path) -> None:
    figure = Figure(figsize=(6, 4.2))
    ax = figure.subplots()
    scales = [row["exploration_scale"] for row in rows]
    ax.plot(scales, [row["its_cost_without_noise"] for row in rows], marker="o",
            label="optimum under exploration noise, played without it")
    ax.plot(scales, [row["optimum_with_noise"] for row in rows], marker=".", linestyle=":",
            label="the same, played with the noise (what MAPPO improves)")
    optimum = rows[0]["deterministic_optimum"]
    ax.axhline(optimum, color="grey", linestyle="--", label=f"deterministic class optimum ({optimum:.4f})")
    ax.axhline(1.02 * optimum, color="grey", linestyle=":", label="issue 18's target: within 2%")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xticks(scales, labels=[f"{scale:g}" for scale in scales])
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("exploration scale s (N(0, s^2) on every action)")
    ax.set_ylabel("exact expected cost")
    ax.set_title(f"{rows[0]['policy_class']}, the known game's instance", fontsize=9)
    ax.legend(fontsize=7)
    figure.tight_layout()
    with atomic_path(path) as partial:
        figure.savefig(partial, dpi=150, format="png")


def main(argv: Optional[Sequence[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scales", nargs="+", type=positive_float, default=list(DEFAULT_SCALES))
    parser.add_argument("--policy-class", choices=POLICY_CLASSES, default="time_invariant_masked")
    parser.add_argument("--out", type=Path, default=Path("results/lqr/exploration_bias"))
    parser.add_argument("--overwrite", action="store_true", help="replace the files of an earlier run in --out")
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    try:
        claim_output_dir(args.out, args.overwrite, OUTPUT_FILES)
    except OutputExistsError as error:
        parser.error(str(error))
    task = lqr.lqr_task("known")
    rows = bias_rows(lqr.game_model(task).instance, args.policy_class, sorted(args.scales))
    lqr.write_csv(args.out / "exploration_bias.csv", rows)
    write_json(args.out / "exploration_bias.json", dict(
        command=" ".join(["python -m benchmarl_gaingain.experiments.lqr_exploration_bias", *argv]),
        game=task.config, rows=rows, versions=package_versions(),
    ))
    plot(rows, args.out / "exploration_bias.png")
    for row in rows:
        print(f"s = {row['exploration_scale']:g}: optimum under noise {row['optimum_with_noise']:.5f}, "
              f"without noise {row['its_cost_without_noise']:.5f} ({100 * row['gap_to_deterministic_optimum']:+.2f}%)")


if __name__ == "__main__":
    main()
