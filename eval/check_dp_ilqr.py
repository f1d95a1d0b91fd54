"""Our DP-iLQR baseline against the public solver of its authors, on one navigation instance.

    python eval/check_dp_ilqr.py [--game paper] [--agents 7] [--instances 0 1 ...] [--out FILE] [--overwrite]

The public solver is ``dpilqr`` (github.com/labicon/dp-ilqr, Williams, Chen and Mehr 2023). It is
not on the package index, and it compiles a C++ dynamics module, so it is not a dependency of this
package; to run this check:

    git clone https://github.com/labicon/dp-ilqr /tmp/dp-ilqr && cd /tmp/dp-ilqr
    pip install cython && python setup.py build_ext --inplace
    PYTHONPATH=/tmp/dp-ilqr python eval/check_dp_ilqr.py

The instances are evaluation instances ``--instances`` of the navigation experiments (seed
1 000 000 + index, the game's preset, its horizon and proximity weight). Each is solved from zero
controls at the experiments' tolerance (relative cost decrease 1e-6, ``navigation.ILQR_TOLERANCE``) by:

- ``dpilqr_native``: dpilqr's centralized ``ilqrSolver`` on its own unicycle model, which
  integrates each 0.05 s step by RK4 with five sub-steps (and linearises by Euler);
- ``dpilqr_euler``: the same solver on the explicit-Euler unicycle that this project's game and
  baseline use (``dp_ilqr.unicycle_step``), i.e. on the very problem our solver solves;
- ``ours_centralized``: ``dp_ilqr.ilqr``, our potential iLQR on the joint system;
- ``ours_dp_ilqr``: ``dp_ilqr.dp_ilqr``, the distributed solver the experiments report;

ours at the experiments' settings (at most 100 iterations per problem or sub-problem).

Every plan's controls are scored under both cost functions (ours, ``NavigationProblem.potential``
rolled out with Euler; dpilqr's ``GameCost`` rolled out with its own model): the two agree on the
Euler model to rounding, which checks that the two codes state the same game. Iterations are
counted sequentially (one backward pass each; ``ours_dp_ilqr`` sums its sub-problems').

The game is not convex (the proximity hinge), so two solvers from the same start may stop in
different local minima (and dpilqr's gives up at its first failed line search, where ours raises
its regularisation and tries again). Two warm starts separate that from a solver error: dpilqr's solver
started from our DP-iLQR plan (``dpilqr_euler_from_ours``), and our centralized solver from
dpilqr's plan (``ours_centralized_from_dpilqr``); a solver that accepts the other's plan with a
change below 1% agrees that it is a local minimum. Writes a JSON with the command, every
instance's solvers (cost, iterations, wall time) and the package versions, by default
``results/navigation/<game>/dpilqr_check.json``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from benchmarl_gaingain.baselines.dp_ilqr import (
    ILQRSettings,
    NavigationProblem,
    dp_ilqr,
    ilqr,
    unicycle_jacobians,
    unicycle_step,
)
from benchmarl_gaingain.experiments.navigation import (
    EVALUATION_SEED_OFFSET,
    FULL,
    ILQR_TOLERANCE,
    TRAINING_AGENTS,
    default_dirs,
    game_config,
)
from benchmarl_gaingain.output_files import claim_output_dir, OutputExistsError, write_json
from benchmarl_gaingain.tasks.unicycle_navigation import GAMES, task_instance
from benchmarl_gaingain.versions import package_versions

# dpilqr's solver gives up on its first failed line search; its cap on iterations is only a guard,
# far above the 10-45 it takes on these instances. Ours run at the experiments' settings.
DPILQR_MAX_ITERATIONS = 1000
OUR_SETTINGS = ILQRSettings(max_iterations=max(FULL.ilqr_budgets), tol=ILQR_TOLERANCE)

try:
    import dpilqr
except ImportError:  # the module docstring says how to install it
    dpilqr = None


def euler_unicycle_model(dt: float):
    """The project's unicycle (explicit Euler, ``dp_ilqr.unicycle_step``) as a dpilqr model."""

    class EulerUnicycle(dpilqr.DynamicalModel):
        def __init__(self):
            super().__init__(4, 2, dt)

        def __call__(self, x, u):
            return unicycle_step(np.asarray(x, dtype=float), np.asarray(u, dtype=float), self.dt)

        def linearize(self, x, u):
            A, B = unicycle_jacobians(torch.as_tensor(np.asarray(x, dtype=float)), self.dt)
            return A.numpy(), B.numpy()

    return EulerUnicycle()


def dpilqr_problem(problem: NavigationProblem, euler: bool):
    """``problem`` stated in dpilqr's classes: one ReferenceCost per robot, its ProximityCost at
    the problem's weight, and either its own unicycle or ours."""
    dpilqr.problem._reset_ids()
    models = [euler_unicycle_model(problem.dt) if euler else dpilqr.UnicycleDynamics4D(problem.dt)
              for _ in range(problem.n_agents)]
    references = [
        dpilqr.ReferenceCost(goal.numpy(), problem.M.numpy(), problem.R.numpy(), problem.M_terminal.numpy())
        for goal in problem.goals
    ]
    cost = dpilqr.GameCost(references, dpilqr.ProximityCost([4] * problem.n_agents, problem.d_prox, [2] * problem.n_agents))
    cost.PROX_WEIGHT = problem.beta
    return dpilqr.ilqrProblem(dpilqr.MultiDynamicalModel(models), cost)


def solve_with_dpilqr(problem: NavigationProblem, euler: bool, initial_controls: torch.Tensor | None = None) -> dict:
    solver = dpilqr.ilqrSolver(dpilqr_problem(problem, euler), problem.horizon)
    backward_passes = 0
    backward_pass = solver._backward_pass

    def counted_backward_pass(X, U):
        nonlocal backward_passes
        backward_passes += 1
        return backward_pass(X, U)

    solver._backward_pass = counted_backward_pass
    started = time.perf_counter()
    start = None if initial_controls is None else initial_controls.reshape(problem.horizon, -1).numpy()
    _, controls, cost = solver.solve(
        problem.x0.numpy().reshape(-1), start, n_lqr_iter=DPILQR_MAX_ITERATIONS, tol=ILQR_TOLERANCE, verbose=False
    )
    seconds = time.perf_counter() - started
    return dict(reported_cost=float(cost), iterations=backward_passes, seconds=seconds,
                controls=torch.as_tensor(controls, dtype=torch.float64).reshape(problem.horizon, problem.n_agents, 2))


def dpilqr_cost(problem: NavigationProblem, controls: torch.Tensor, euler: bool) -> float:
    """dpilqr's own cost of these controls, rolled out with its model (or ours)."""
    solver = dpilqr.ilqrSolver(dpilqr_problem(problem, euler), problem.horizon)
    _, cost = solver._rollout(problem.x0.numpy().reshape(-1, 1), controls.reshape(problem.horizon, -1).numpy())
    return float(cost)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--game", choices=sorted(GAMES), default=FULL.game)
    parser.add_argument("--agents", type=int, default=TRAINING_AGENTS)
    parser.add_argument("--instances", type=int, nargs="+", default=[0],
                        help="indices of evaluation instances (seeds 1 000 000 + index)")
    parser.add_argument("--out", type=Path, help="default results/navigation/<game>/dpilqr_check.json")
    parser.add_argument("--overwrite", action="store_true")
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    if dpilqr is None:
        parser.error("the public dpilqr package is not importable; the module docstring says how to install it")
    if args.agents < 2 or min(args.instances) < 0:
        parser.error(f"--agents {args.agents} --instances {args.instances}: expected at least 2 robots and indices >= 0")
    out = args.out or default_dirs(args.game, quick=False)[0] / "dpilqr_check.json"
    try:
        claim_output_dir(out.parent, args.overwrite, [out.name])
    except OutputExistsError as error:
        parser.error(str(error))
    torch.set_num_threads(1)
    config = game_config(FULL, args.agents) | {"game": args.game}
    instances = [check_instance(*task_instance(config, EVALUATION_SEED_OFFSET + index)) for index in tqdm(args.instances, desc="instances")]
    gaps = {name: [instance["solvers"][name]["gap_to_dpilqr_euler"] for instance in instances]
            for name in instances[0]["solvers"]}
    summary = {}
    for name, values in gaps.items():
        iterations = [instance["solvers"][name]["iterations"] for instance in instances]
        summary[name] = dict(
            mean_gap=float(np.mean(values)), min_gap=float(min(values)), max_gap=float(max(values)),
            instances_at_most_1_percent_above=int(sum(value <= 0.01 for value in values)),
            mean_iterations=float(np.mean(iterations)),
        )
        print(f"{name:>28}: vs dpilqr on Euler, mean {100 * np.mean(values):+.2f}%, range {100 * min(values):+.2f}% "
              f"to {100 * max(values):+.2f}% over {len(values)} instances, {np.mean(iterations):.1f} iterations")
    for warm in ("dpilqr_euler_from_ours", "ours_centralized_from_dpilqr"):
        changes = [instance["solvers"][warm]["change_from_start"] for instance in instances]
        summary[warm]["largest_change_from_start"] = float(min(changes))
        print(f"{warm:>28}: largest change from its start {100 * min(changes):+.3f}%")
    write_json(out, dict(
        command=" ".join(["python eval/check_dp_ilqr.py", *argv]), game=args.game, n_agents=args.agents,
        tolerance=ILQR_TOLERANCE, summary=summary, instances=instances,
        dpilqr_source="github.com/labicon/dp-ilqr", versions=package_versions(),
    ))
    print(f"wrote {out}")


def check_instance(problem: NavigationProblem, side: float) -> dict:
    """Every solver of the module docstring on ``problem``: cost, iterations, seconds, and each plan
    scored under both codes' costs."""
    settings = OUR_SETTINGS
    solvers = {name: solve_with_dpilqr(problem, euler) for name, euler in (("dpilqr_native", False), ("dpilqr_euler", True))}
    started = time.perf_counter()
    centralized = ilqr(problem, settings=settings)
    solvers["ours_centralized"] = dict(reported_cost=centralized.cost, iterations=len(centralized.history),
                                       seconds=time.perf_counter() - started, controls=centralized.us)
    started = time.perf_counter()
    distributed = dp_ilqr(problem, settings=settings)
    solvers["ours_dp_ilqr"] = dict(
        reported_cost=distributed.potential, seconds=time.perf_counter() - started, controls=distributed.us,
        iterations=sum(len(sub.history) for rnd in distributed.rounds for sub in rnd.subproblems),
    )
    solvers["dpilqr_euler_from_ours"] = solve_with_dpilqr(problem, True, distributed.us)
    started = time.perf_counter()
    warm = ilqr(problem, us_init=solvers["dpilqr_euler"]["controls"], settings=settings)
    solvers["ours_centralized_from_dpilqr"] = dict(reported_cost=warm.cost, iterations=len(warm.history),
                                                   seconds=time.perf_counter() - started, controls=warm.us)

    rows = {}
    for name, solved in solvers.items():
        controls = solved.pop("controls")
        rows[name] = dict(
            **solved, cost_ours_euler=float(problem.potential(problem.rollout(controls), controls)),
            cost_dpilqr_euler=dpilqr_cost(problem, controls, euler=True),
            cost_dpilqr_native=dpilqr_cost(problem, controls, euler=False),
        )
    # dpilqr's solve() returns the cost of its line search's last candidate, which is not the
    # returned plan's when that search failed: every comparison uses the plans' own costs.
    reference = rows["dpilqr_euler"]["cost_ours_euler"]
    for name, row in rows.items():
        row["gap_to_dpilqr_euler"] = row["cost_ours_euler"] / reference - 1.0
    for warm, start in (("dpilqr_euler_from_ours", "ours_dp_ilqr"), ("ours_centralized_from_dpilqr", "dpilqr_euler")):
        rows[warm]["change_from_start"] = rows[warm]["cost_ours_euler"] / rows[start]["cost_ours_euler"] - 1.0
    return dict(x0=problem.x0.tolist(), goals=problem.goals.tolist(), arena_side=side, solvers=rows)


if __name__ == "__main__":
    main()
