"""Robotarium experiment: 3 pursuers (red) vs 3 evaders (green), zero-shot from the policies
trained in VMAS (benchmarl-gaingain's 3v3 game).

Needs numpy and rps (robotarium-python-simulator) only. Files beside this script:
numpy_policy.py (the policies' forward pass and the control loop), pursuer.npz and evader.npz
(weights), game.json (the arena mapping, the virtual obstacles and the initial conditions).
Each policy action is held for game["steps_per_action"] iterations; every iteration the
command goes through rps's barrier certificate (collisions, arena boundary) and its
near-identity projection to unicycle velocities. The game ends when every evader is trapped
(numpy_policy.TrapRule, with game["trap"]: a pursuer within the trap distance and the evader
moving at under a fraction of its commanded speed for the hold time) or after the episode;
each evader's time to trap is printed at the end. Traps are judged at the end of each policy
step, so a run cut short by --iterations leaves its last partial step unjudged.

    python main.py                          # on the Robotarium, or with the simulator's figure
    python main.py --headless --iterations 50

The simulator's figure needs a matplotlib that still takes RegularPolygon's radius
positionally: rps 0.0.0 (PyPI) fails with matplotlib 3.11 unless --headless.
"""

import argparse
from pathlib import Path

import matplotlib.patches as patches
import numpy as np

from numpy_policy import ArenaMap, load_game, robotarium_loop

HERE = Path(__file__).resolve().parent


def show_game(robots, game):
    """Team colours on the robots and the (virtual) obstacles on the arena."""
    for robot, chassis in enumerate(robots.chassis_patches):
        chassis.set_facecolor("#d62728" if robot < game["n_pursuers"] else "#2ca02c")
    arena = ArenaMap.from_config(game["arena"])
    radius = arena.scale * game["obstacle_radius"]
    for centre in arena.to_physical(np.asarray(game["obstacles"])):
        robots.axes.add_patch(patches.Circle(centre, radius, color="0.2", zorder=0))


def main(argv=None):
    parser = argparse.ArgumentParser(description="3v3 pursuit-evasion on the Robotarium")
    parser.add_argument("--headless", action="store_true", help="no figure, not in real time")
    parser.add_argument("--iterations", type=int, default=None, help="default: the whole episode")
    args = parser.parse_args(argv)
    game, controller = load_game(HERE)
    loop = robotarium_loop(game, controller, show_figure=not args.headless)
    if not args.headless:
        show_game(loop.robotarium, game)
    trace = loop.run(args.iterations or game["iterations"])
    for evader, seconds in enumerate(trace.trapped_at):
        print(f"evader {evader}: " + ("free" if np.isnan(seconds) else f"trapped at {seconds:.2f} s"))
    print(f"game over after {len(trace.command_change)} iterations")
    loop.robotarium.call_at_scripts_end()


if __name__ == "__main__":
    main()
