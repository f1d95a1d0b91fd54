"""Zero-shot transfer of the 3v3 pursuer and evader policies to the Robotarium's Python
simulator (``rps``, PyPI ``robotarium-python-simulator``), and the Robotarium submission.

    python -m benchmarl_gaingain.transfer.robotarium --policies policies/mappo/attention_gain \
        [policies/mappo/mlp ...] [--safety-radius 0.17 [0.13 ...]] [--episodes N] [--quick] \
        [--out results/robotarium] [--overwrite]
    python -m benchmarl_gaingain.transfer.robotarium --policies policies/mappo/attention_gain \
        --export robotarium_submission [--safety-radius R] [--overwrite]

The first plays every policy folder at every safety radius, in VMAS and in rps on the same
episodes, into ``<out>/<algorithm>_<architecture>/safety_<R>/`` (``--quick``: under
``results/robotarium/quick/``, so that a smoke run never replaces the full results):
``snapshots.png`` (4 times of episode 0, trapped evaders ringed), ``episode0.gif``,
``episodes.csv`` (per episode: each evader's time to trap in VMAS and in rps, catches,
minimum distances, barrier interventions, ...) and ``summary.json`` (command, seed,
versions, the game); and ``<out>/transfer.csv`` / ``transfer.json``, one row per folder and
radius. The second writes a folder that runs on the Robotarium with numpy and rps only:
``main.py``, ``numpy_policy.py`` (this package's forward pass, control loop and trap rule),
``pursuer.npz``, ``evader.npz`` (weights) and ``game.json`` (mapping, trap rule, obstacles and
initial conditions of episode 0). Both replace the files of an earlier run only with
``--overwrite``, and need the optional simulator: ``pip install -e ".[robotarium]"``. Attention-gain
policies run in rps through the numpy forward pass the submission uses; other architectures
(MLP, GNN) through their torch policy.

The mapping, training frame (VMAS: [-1, 1]^2 m, steps of dt = 0.1 s) -> Robotarium:

- Space: one scale for both axes, so that a radius means the same in every direction. The
  training arena becomes the largest square centred in the Robotarium's 3.2 x 2.0 m arena
  (2 x 2 m); that square is the boundary the barrier certificate enforces, which keeps control
  points safety_radius / 2 inside it, so scale = (1 - safety_radius / 2) / 1 m: 0.915 at the
  Robotarium's default 0.17 m, 0.935 at the authors' 0.13 m. The catch radius (0.125 m) and the
  observation radius (1 m) shrink by the same factor on the robots (``summary.json`` lists
  both). Observations are computed in the training frame from the robots' positions mapped
  back, so the policies see the geometry they were trained on (obstacles included; on the
  Robotarium they are virtual, drawn, not physical).
- Time: each policy action is held for ``steps_per_action`` Robotarium iterations (33 ms
  each), the fewest that keep the fastest agent (evaders, 1.3 m/s) under the certificate's
  0.2 m/s: 19 at both radii, so one training second lasts 6.27 physical seconds and an episode
  (100 steps) 1900 iterations, 63 s.
- Action -> velocity. BenchMARL's MAPPO actor is a TanhNormal; its deterministic action is
  tanh(loc) (clamped to +-(1 - 1e-6)) mapped onto the action bounds [-1, 1]. VMAS's
  simple_tag makes it a force u_multiplier * action (3 for pursuers, 4 for evaders) on a
  unit mass; each 0.1 s step damps the velocity by (1 - 0.25) and integrates the force over
  10 substeps, clamping the speed to max_speed (1.0, 1.3 m/s). Each robot tracks such a
  virtual VMAS body: the policy acts on the robot's position and the body's velocity, the
  VMAS step advances that velocity, and the velocity (in m/s on the Robotarium) is the
  holonomic command. The body's velocity, not the robot's measured one, is what the policies
  observe: in VMAS the arena wall clamps positions and leaves velocities alone, so an agent
  pressed against it still observes the velocity it pushes with; a measured velocity would
  be zero there, a state never seen in training (measured velocities made the pursuers wander
  off in a trial run). Every iteration the command goes through rps's single-integrator
  barrier certificate with boundary (collisions and the square) and its near-identity
  projection (``create_si_to_uni_mapping``, 0.05 m); the unicycle command is finally scaled
  down, curvature kept, where a wheel would exceed its speed limit.

Capture. The certificate keeps control points ``safety_radius`` apart, more than the game's
0.125 m catch on the robots (0.114 m), so catches cannot happen on the Robotarium; they are
still counted (``robotarium_catches``, as VMAS counts them, on the points mapped back), with
``robotarium_contacts`` at 0.2 m physical (the authors' count). The capture both simulators
report is ``numpy_policy.TrapRule``: an evader is trapped once a pursuer has been within
safety_radius + 0.05 m of it (physical, between control points) and it has moved at under a
quarter of its commanded speed for at least 1 s, judged at the end of every policy step
(so 2 steps, 1.25 s); the game ends when every evader is trapped (rps stops there; VMAS runs
its 100 steps and the same rule is applied to them, with VMAS's positions and the velocity
its point-mass step would give the action, both mapped to the Robotarium's scale and clock).
A barrier intervention is an iteration where the certificate changed some robot's command by
more than ``INTERVENTION_TOL``: rps runs cvxopt with relaxed tolerances (1e-2), whose
solutions move commands by up to about 0.012 m/s even when no constraint is active.
``wall_interventions`` counts those in which every robot whose command changed was within
``WALL_GAP`` of the boundary the certificate enforces (a robot pushing into the arena's edge,
as VMAS agents do against its wall).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import itertools
import math
import shutil
import sys
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Callable, Dict, Tuple

import numpy as np
import pandas as pd
import torch
from benchmarl.environments import task_config_registry
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tqdm import tqdm

from benchmarl_gaingain.evaluation import game_of, OWN_POSITION, OWN_VELOCITY, role_groups, rollout_steps
from benchmarl_gaingain.models.tokens import EntityLayout
from benchmarl_gaingain.output_files import atomic_path, claim_output_dir, int_at_least, OutputExistsError, write_json
from benchmarl_gaingain.policy_io import attention_gain_actor, FULL_OBSERVATION_OPTION, load_group_policy, LoadedPolicy
from benchmarl_gaingain.stats import cumulative_catches
from benchmarl_gaingain.transfer import numpy_policy
from benchmarl_gaingain.transfer.numpy_policy import (
    ACTIVATIONS,
    ArenaMap,
    GAME_FILE,
    GameController,
    NumpyPolicy,
    robotarium_loop,
    TeamDynamics,
    Trace,
    TrapMonitor,
)
from benchmarl_gaingain.versions import package_versions

TASK = "gaingain/simple_tag_3v3"
TEAMS = ("pursuer", "evader")
RESULTS = Path("results/robotarium")
TEMPLATE = Path(__file__).resolve().parent / "submission_template"
RESULT_FILES = ("episodes.csv", "snapshots.png", "episode0.gif", "summary.json")
TABLE_FILES = ("transfer.csv", "transfer.json")
SUBMISSION_FILES = ("main.py", "numpy_policy.py", "pursuer.npz", "evader.npz", GAME_FILE)
# rps and the QP solver its barrier certificates use are an optional dependency (extra "robotarium").
SIMULATOR_MODULES = ("rps.robotarium", "cvxopt")
SIMULATOR_INSTALL = 'pip install -e ".[robotarium]" (or: pip install robotarium-python-simulator cvxopt)'

# rps's own defaults, written out because game.json passes them to the submission.
BARRIER_GAIN, MAGNITUDE_LIMIT = 100, 0.2
ROBOTARIUM_SAFETY_RADIUS = 0.17  # m, rps's default
AUTHORS_SAFETY_RADIUS = 0.13  # m, the authors' simple_tag_robotarium.py
MIN_SAFETY_RADIUS = 0.12  # m, rps refuses less (robot diameter plus the projection point)
TRAP_MARGIN = 0.05  # m beyond the safety radius (numpy_policy.TrapRule)
TRAP_SPEED_FRACTION = 0.25
TRAP_HOLD_TIME = 1.0  # s, physical
PROJECTION_DISTANCE = 0.05
ANGULAR_VELOCITY_LIMIT = math.pi
INTERVENTION_TOL = 0.02  # m/s; above cvxopt's tolerance noise (see the module docstring)
WALL_GAP = 0.1  # m
CONTACT_RADIUS = 0.2  # m, physical
START_CLEARANCE = 0.02  # m beyond the certificate's safety radius, between initial robot centres
QUICK_EPISODES, QUICK_STEPS = 2, 20


# ---------------------------------------------------------------------------- policies
def policy_arrays(policy: TensorDictModuleBase, name: str = "policy") -> Dict[str, np.ndarray]:
    """The arrays ``NumpyPolicy`` reads: a BenchMARL TanhNormal actor whose network is a
    decentralised attention gain on an entity layout (our 3v3 policies)."""
    model, head = attention_gain_actor(policy, name)
    decentralised_actor = not model.centralised and not model.extra_names and model.stochastic
    if not isinstance(model.layout, EntityLayout) or not decentralised_actor or model.relay is not None:
        raise ValueError(
            f"{name}: the numpy forward pass covers decentralised stochastic actors on an entity "
            f"layout without relay; got layout {model.layout.name!r}, centralised={model.centralised}, "
            f"extra inputs {model.extra_names}, stochastic={model.stochastic}, relay_teammates={model.relay is not None}"
        )
    first = model.gain_net.layers[0]
    activations = [type(m).__name__ for m in (first.beta, first.chi, first.psi)]
    unsupported = sorted(set(activations) - set(ACTIVATIONS))
    if unsupported:
        raise ValueError(
            f"{name}: activations {unsupported} have no numpy version; supported {sorted(ACTIVATIONS)}"
        )
    arrays = {
        "gather_index": model.layout.gather_index.numpy(),
        "flag_index": model.layout.flag_index.numpy(),
        "type_codes": model.layout.type_codes.numpy(),
        "state_dim": np.array(model.state_dim),
        "comm_radius": np.array(np.nan if model.comm_radius is None else model.comm_radius),
        "activations": np.array(activations),
        "n_layers": np.array(len(model.gain_net.layers)),
        "action_low": head.distribution_kwargs["low"].numpy(),
        "action_high": head.distribution_kwargs["high"].numpy(),
    }
    for i, layer in enumerate(model.gain_net.layers):
        for key, linear in (("qkv", layer.query_key_value), ("out", layer.output)):
            arrays[f"layer{i}_{key}_w"] = linear.weight.detach().numpy()
            arrays[f"layer{i}_{key}_b"] = linear.bias.detach().numpy()
    return arrays


def load_team_policies(folder: Path) -> Dict[str, LoadedPolicy]:
    teams = {
        team: load_group_policy(folder / f"{team}.pt", group=role_groups(TASK)[team], expected_task=TASK)
        for team in TEAMS
    }
    for policy in teams.values():
        if policy.task_config.get(FULL_OBSERVATION_OPTION):
            raise ValueError(
                f"{policy.source} was trained with {FULL_OBSERVATION_OPTION}="
                f"{policy.task_config[FULL_OBSERVATION_OPTION]}; the transfer observes within the "
                f"observation radius only (numpy_policy.observations), so it plays local policies"
            )
    return teams


# ---------------------------------------------------------------------------- the game
def robotarium_constants(n_robots: int) -> dict:
    """The simulator's arena and timing, from an rps Robotarium (not shown)."""
    import rps.robotarium as robotarium

    robots = robotarium.Robotarium(
        number_of_robots=n_robots,
        show_figure=False,
        sim_in_real_time=False,
        initial_conditions=np.zeros((3, n_robots)),
    )
    x, y, width, height = robots.boundaries
    return {
        "robotarium_boundary_points": [x, x + width, y, y + height],
        "time_step": robots.time_step,
        "robot_diameter": robots.robot_diameter,
    }


def check_safety_radius(safety_radius: float) -> float:
    if not MIN_SAFETY_RADIUS <= safety_radius < 1.0:
        raise ValueError(
            f"safety radius {safety_radius} m: rps's certificate needs at least {MIN_SAFETY_RADIUS} m "
            f"(robot diameter and projection point), and it must leave room in the arena (< 1 m); "
            f"the Robotarium's default is {ROBOTARIUM_SAFETY_RADIUS}, the authors ran {AUTHORS_SAFETY_RADIUS}"
        )
    return safety_radius


def arena_map(
    robotarium_points, safety_radius: float, bound: float, fastest: float, dt: float, time_step: float
) -> Tuple[ArenaMap, int, list]:
    """The training arena [-bound, bound]^2 onto the largest square centred in the Robotarium's
    arena, isotropically: returns the map, the iterations per action that keep the fastest
    agent under the certificate's speed limit, and that square's [x0, x1, y0, y1], the boundary
    the certificate enforces (it keeps control points safety_radius / 2 inside)."""
    x0, x1, y0, y1 = robotarium_points
    if not math.isclose(x0 + x1, 0.0, abs_tol=1e-9) or not math.isclose(y0 + y1, 0.0, abs_tol=1e-9):
        raise ValueError(f"the map centres the training arena on the origin; the Robotarium arena {robotarium_points} is not centred there")
    half = min(x1 - x0, y1 - y0) / 2
    scale = (half - check_safety_radius(safety_radius) / 2) / bound
    steps_per_action = math.ceil(scale * fastest / MAGNITUDE_LIMIT * dt / time_step)
    return ArenaMap(scale, steps_per_action * time_step / dt, bound), steps_per_action, [-half, half, -half, half]


def game_config(policies: Dict[str, LoadedPolicy], episodes: int, seed: int, steps: int, safety_radius: float):
    """The game shared by all episodes, and each episode's (obstacles, initial points) in the
    training frame: the initial states ``evaluation.play`` uses for these episodes (the same
    task config, number of environments and seed; its rollout starts with this reset)."""
    policy = policies["pursuer"]
    task = task_config_registry[policy.task_name].get_task(policy.task_config)
    env = task.get_env_fun(num_envs=episodes, continuous_actions=True, seed=seed, device="cpu")()
    env.reset()
    vmas_env = env._env  # torchrl's VmasEnv keeps the VMAS environment there
    world, scenario = vmas_env.world, vmas_env.scenario
    agents = torch.stack([agent.state.pos for agent in world.agents], dim=1).numpy().copy()
    obstacles = torch.stack([obstacle.state.pos for obstacle in world.landmarks], dim=1).numpy().copy()
    groups = role_groups(TASK)
    teams = {team: [a for a in world.agents if a.name.startswith(groups[team])] for team in TEAMS}
    # VMAS exposes no getters for the world's drag and substeps.
    dynamics = {
        team: {
            "u_multiplier": float(members[0].u_multiplier),
            "max_speed": float(members[0].max_speed),
            "mass": float(members[0].mass),
            "drag": float(members[0].drag if members[0].drag is not None else world._drag),
            "dt": float(world.dt),
            "substeps": int(world._substeps),
        }
        for team, members in teams.items()
    }
    n_robots = len(world.agents)
    constants = robotarium_constants(n_robots)
    arena, steps_per_action, square = arena_map(
        constants["robotarium_boundary_points"],
        safety_radius,
        float(world.x_semidim),
        max(d["max_speed"] for d in dynamics.values()),
        float(world.dt),
        constants["time_step"],
    )
    game = {
        "format": "benchmarl-gaingain/robotarium/2",
        "n_pursuers": len(teams["pursuer"]),
        "arena": {
            "scale": arena.scale,
            "time_dilation": arena.time_dilation,
            "training_bound": arena.training_bound,
        },
        "steps_per_action": steps_per_action,
        "policy_steps": steps,
        "iterations": steps * steps_per_action,
        "dynamics": dynamics,
        "observation_radius": float(scenario.observation_radius),
        "catch_radius": float(scenario.catch_radius),
        "obstacle_radius": float(world.landmarks[0].shape.radius),
        "physical_radii_m": {
            name: arena.scale * radius
            for name, radius in (
                ("catch", float(scenario.catch_radius)),
                ("observation", float(scenario.observation_radius)),
                ("obstacle", float(world.landmarks[0].shape.radius)),
            )
        },
        "barrier": {"barrier_gain": BARRIER_GAIN, "safety_radius": safety_radius, "magnitude_limit": MAGNITUDE_LIMIT},
        "boundary_points": square,
        "trap": {
            "distance": safety_radius + TRAP_MARGIN,
            "speed_fraction": TRAP_SPEED_FRACTION,
            "hold_time": TRAP_HOLD_TIME,
        },
        "projection_distance": PROJECTION_DISTANCE,
        "angular_velocity_limit": ANGULAR_VELOCITY_LIMIT,
        **constants,
    }
    env.close()
    return game, list(zip(obstacles, agents))


def separate(
    points: np.ndarray, min_distance: float, half_extent: np.ndarray, rounds: int = 200
) -> np.ndarray:
    """Moves points [N, 2] apart pairwise until all are >= min_distance apart, inside the box."""
    points = points.copy()
    for _ in range(rounds):
        moved = False
        for i, j in itertools.combinations(range(len(points)), 2):
            offset = points[j] - points[i]
            distance = np.linalg.norm(offset)
            if distance < min_distance - 1e-9:
                direction = offset / distance if distance > 0 else np.array([1.0, 0.0])
                # A little more than half the gap each: where the box clips one point, the
                # gap still halves every round and closes in a few dozen rounds.
                push = ((min_distance - distance) / 2 + 1e-6) * direction
                points[i] -= push
                points[j] += push
                moved = True
        points = np.clip(points, -half_extent, half_extent)
        if not moved:
            return points
    raise RuntimeError(
        f"could not place {len(points)} robots {min_distance} m apart in a box of half-extent {half_extent}"
    )


def episode_game(
    game: dict, obstacles: np.ndarray, starts: np.ndarray, rng: np.random.Generator
) -> Tuple[dict, float]:
    """One episode's game: VMAS's obstacles, and its agents as the robots' control points,
    moved apart where two would start inside the certificate's safety distance (VMAS lets
    agents spawn overlapping). Headings are random, so the spacing also leaves room for each
    robot's centre, projection_distance behind its point. Returns the game and the largest move (m)."""
    arena = ArenaMap.from_config(game["arena"])
    wanted = arena.to_physical(starts)
    spacing = game["barrier"]["safety_radius"] + START_CLEARANCE + 2 * game["projection_distance"]
    points = separate(wanted, spacing, arena.half_extent())
    heading = rng.uniform(-math.pi, math.pi, len(points))
    centres = points - game["projection_distance"] * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    episode = {
        **game,
        "obstacles": obstacles.tolist(),
        "initial_conditions": np.concatenate([centres.T, heading[None]]).tolist(),
    }
    return episode, float(np.linalg.norm(points - wanted, axis=-1).max())


class TorchTeamPolicy:
    """A team's BenchMARL policy as the controller calls a team: observations [n_agents, obs]
    -> deterministic actions [n_agents, U]; for architectures without a numpy forward pass."""

    def __init__(self, loaded: LoadedPolicy):
        self.policy, self.group = loaded.policy, loaded.group

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        observation = torch.as_tensor(obs, dtype=torch.float32)[None]
        td = TensorDict({(self.group, "observation"): observation}, batch_size=[1])
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            self.policy(td)
        return td[self.group, "action"][0].double().numpy()


def team_policy(loaded: LoadedPolicy) -> Callable[[np.ndarray], np.ndarray]:
    """The attention gain through the numpy pass the submission runs; any other model in torch."""
    if loaded.model_name == "attention_gain":
        return NumpyPolicy(policy_arrays(loaded.policy, str(loaded.source)))
    return TorchTeamPolicy(loaded)


# ---------------------------------------------------------------------------- metrics
def trap_columns(simulator: str, trapped_at: np.ndarray) -> dict:
    """Per-episode trap columns: how many evaders were trapped, when the game ended (every
    evader trapped; NaN if not) and each evader's time to trap (s; NaN if never)."""
    trapped = ~np.isnan(trapped_at)
    return {
        f"{simulator}_trapped": int(trapped.sum()),
        f"{simulator}_game_end_s": float(trapped_at.max()) if trapped.all() else math.nan,
        **{f"{simulator}_trap_s_evader{i}": float(t) for i, t in enumerate(trapped_at)},
    }


def vmas_trap_times(played: TensorDictBase, game: dict) -> np.ndarray:
    """The trap rule on a VMAS rollout (``evaluation.rollout_steps``), [episodes, evaders]:
    every step's positions before and after, and as the command the velocity VMAS's point mass
    would reach from the action with no wall or contact (``TeamDynamics``), all mapped to the
    Robotarium's scale and clock."""
    arena = ArenaMap.from_config(game["arena"])
    groups = role_groups(TASK)
    before, after, commanded = [], [], []
    for team in TEAMS:
        observation = played[groups[team], "observation"].double().numpy()  # [episodes, steps, agents, obs]
        action = played[groups[team], "action"].double().numpy()
        before.append(observation[..., OWN_POSITION])
        after.append(played["next", groups[team], "observation"][..., OWN_POSITION].double().numpy())
        commanded.append(TeamDynamics(**game["dynamics"][team]).next_velocity(observation[..., OWN_VELOCITY], action))
    before, after, commanded = (np.concatenate(parts, axis=-2) for parts in (before, after, commanded))
    times = []
    for episode in range(before.shape[0]):
        monitor = TrapMonitor.for_game(game, n_robots=before.shape[2])
        for step in range(before.shape[1]):
            monitor.update(
                arena.to_physical(before[episode, step]),
                arena.to_physical(after[episode, step]),
                arena.velocity_to_physical(commanded[episode, step]),
            )
        times.append(monitor.trapped_at)
    return np.stack(times)


def episode_metrics(game: dict, trace: Trace) -> dict:
    arena = ArenaMap.from_config(game["arena"])
    n_pursuers = game["n_pursuers"]
    points = np.swapaxes(trace.points, 1, 2)  # [iterations + 1, N, 2]
    centres = np.swapaxes(trace.poses[:, :2], 1, 2)
    # The states after each policy step, as VMAS counts catches on them.
    after_steps = points[game["steps_per_action"] :: game["steps_per_action"]]

    def catches(positions, radius):
        tensor = torch.from_numpy(positions)
        return int(cumulative_catches(tensor[:, :n_pursuers], tensor[:, n_pursuers:], catch_radius=radius))

    changed = trace.command_change > INTERVENTION_TOL  # [iterations, N]
    at_wall = (arena.half_extent() - np.abs(points[:-1])).min(axis=-1) < WALL_GAP
    pairs = np.array(list(itertools.combinations(range(points.shape[1]), 2)))
    centre_distance = np.linalg.norm(centres[:, pairs[:, 0]] - centres[:, pairs[:, 1]], axis=-1)
    chase = np.linalg.norm(points[:, n_pursuers:, None] - points[:, None, :n_pursuers], axis=-1)
    x0, x1, y0, y1 = game["robotarium_boundary_points"]
    x, y = centres[..., 0], centres[..., 1]
    outside = (x < x0) | (x > x1) | (y < y0) | (y > y1)
    training = arena.to_training(points)
    obstacle_distance = np.linalg.norm(training[:, :, None] - np.asarray(game["obstacles"]), axis=-1)
    return {
        **trap_columns("robotarium", trace.trapped_at),
        "robotarium_catches": catches(arena.to_training(after_steps), game["catch_radius"]),
        "robotarium_contacts": catches(after_steps, CONTACT_RADIUS),
        "min_distance_m": float(centre_distance.min()),
        "min_pursuer_evader_m": float(chase.min()),
        "barrier_interventions": int(changed.any(axis=-1).sum()),
        "wall_interventions": int((changed.any(axis=-1) & (at_wall | ~changed).all(axis=-1)).sum()),
        "iterations": len(trace.command_change),
        "max_command_change": float(trace.command_change.max()),
        "collision_iterations": int((centre_distance <= game["robot_diameter"]).any(axis=-1).sum()),
        "boundary_iterations": int(outside.any(axis=-1).sum()),
        "obstacle_incursions": int((obstacle_distance < game["obstacle_radius"]).sum()),
    }


# ---------------------------------------------------------------------------- figures
def _draw(ax, game: dict, trace: Trace, iteration: int) -> None:
    import matplotlib.patches as patches

    arena = ArenaMap.from_config(game["arena"])
    x0, x1, y0, y1 = game["robotarium_boundary_points"]
    ax.clear()
    ax.add_patch(patches.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, color="k"))
    half = arena.half_extent()
    ax.add_patch(
        patches.Rectangle((-half, -half), 2 * half, 2 * half, fill=False, color="0.6", linestyle="--", linewidth=0.8)
    )
    radius = arena.scale * game["obstacle_radius"]
    for centre in arena.to_physical(np.asarray(game["obstacles"])):
        ax.add_patch(patches.Circle(centre, radius, color="0.2"))
    poses = trace.poses[: iteration + 1]
    now = iteration * game["time_step"]
    for robot in range(poses.shape[2]):
        colour = "tab:red" if robot < game["n_pursuers"] else "tab:green"
        ax.plot(poses[:, 0, robot], poses[:, 1, robot], color=colour, linewidth=0.8, alpha=0.6)
        x, y, theta = poses[-1, :, robot]
        ax.add_patch(patches.Circle((x, y), game["robot_diameter"] / 2, color=colour))
        ax.plot([x, x + 0.09 * np.cos(theta)], [y, y + 0.09 * np.sin(theta)], color="k", linewidth=1)
        evader = robot - game["n_pursuers"]
        if evader >= 0 and trace.trapped_at[evader] <= now + 1e-9:
            ax.add_patch(patches.Circle((x, y), game["trap"]["distance"], fill=False, color="k", linewidth=1.2))
    trapped = int((trace.trapped_at <= now + 1e-9).sum())
    ax.set_xlim(x0 - 0.05, x1 + 0.05)
    ax.set_ylim(y0 - 0.05, y1 + 0.05)
    ax.set_aspect("equal")
    ax.set_axis_off()
    ax.set_title(f"t = {now:.0f} s, {trapped} of {len(trace.trapped_at)} evaders trapped", fontsize=9)


def snapshot_figure(game: dict, trace: Trace, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    last = len(trace.command_change)
    fig, axes = plt.subplots(2, 2, figsize=(8, 5.4))
    for ax, fraction in zip(axes.flat, (0, 1 / 3, 2 / 3, 1)):
        _draw(ax, game, trace, round(fraction * last))
    fig.suptitle(
        "rps simulator: pursuers (red) vs evaders (green), obstacles (black), trails; "
        "ring: trapped evader (trap distance)",
        fontsize=9,
    )
    fig.tight_layout()
    with atomic_path(path) as partial:
        fig.savefig(partial, dpi=120)
    plt.close(fig)


def animation(game: dict, trace: Trace, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    frames = range(0, len(trace.command_change) + 1, game["steps_per_action"])  # one frame per policy step
    fig, ax = plt.subplots(figsize=(4.8, 3.2))
    movie = FuncAnimation(fig, lambda i: _draw(ax, game, trace, i), frames=frames)
    with atomic_path(path) as partial:
        movie.save(partial, writer=PillowWriter(fps=10), dpi=80)
    plt.close(fig)


# ---------------------------------------------------------------------------- commands
def require_simulator() -> None:
    """Raises ModuleNotFoundError with the install command when rps or cvxopt is missing."""
    for module in SIMULATOR_MODULES:
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as missing:
            raise ModuleNotFoundError(
                f"the Robotarium simulator is not installed ({missing}); install it with {SIMULATOR_INSTALL}"
            ) from missing


def _versions() -> dict:
    found = package_versions()
    for name in ("robotarium-python-simulator", "cvxopt", "matplotlib", "pillow"):
        try:
            found[name] = version(name)
        except PackageNotFoundError:
            found[name] = None
    return found


def _with_steps(policy: LoadedPolicy, steps: int) -> LoadedPolicy:
    return dataclasses.replace(policy, task_config={**policy.task_config, "max_steps": steps})


def setting_folder(policies_dir: Path, safety_radius: float) -> Path:
    """``<algorithm>_<architecture>/safety_<R>`` of a ``policies/<algorithm>/<architecture>`` folder."""
    policies_dir = Path(policies_dir)
    return Path(f"{policies_dir.parent.name}_{policies_dir.name}") / f"safety_{safety_radius:g}"


def run(
    policies_dir: Path,
    episodes: int,
    seed: int,
    steps: int | None = None,
    out: Path = RESULTS,
    command: str | None = None,
    safety_radius: float = ROBOTARIUM_SAFETY_RADIUS,
) -> pd.DataFrame:
    """Both teams' policies in VMAS (``evaluation.rollout_steps``) and in rps on the same
    episodes, into ``out``; ``command`` is recorded in summary.json (default: this call)."""
    loaded = load_team_policies(Path(policies_dir))
    if steps is not None:
        loaded = {team: _with_steps(policy, steps) for team, policy in loaded.items()}
    steps = loaded["pursuer"].task_config["max_steps"]
    game, starts = game_config(loaded, episodes, seed, steps, safety_radius)
    played = rollout_steps([loaded["pursuer"], loaded["evader"]], episodes=episodes, seed=seed)
    vmas_catches = game_of(TASK).metric(played["next"], loaded["pursuer"].task_config)
    vmas_traps = vmas_trap_times(played, game)
    teams = {team: team_policy(policy) for team, policy in loaded.items()}
    rng = np.random.default_rng(seed)
    rows = []
    for episode, (obstacles, start) in enumerate(tqdm(starts, desc=f"rps episodes, {policies_dir}, r_s {safety_radius:g}")):
        episode_setup, shift = episode_game(game, obstacles, start, rng)
        controller = GameController.from_config(episode_setup, teams["pursuer"], teams["evader"])
        trace = robotarium_loop(episode_setup, controller, show_figure=False).run(episode_setup["iterations"])
        rows.append(
            {
                "episode": episode,
                **trap_columns("vmas", vmas_traps[episode]),
                "vmas_catches": int(vmas_catches[episode]),
                **episode_metrics(episode_setup, trace),
                "start_shift_m": shift,
            }
        )
        if episode == 0:
            first = episode_setup, trace
    table = pd.DataFrame(rows)
    with atomic_path(out / "episodes.csv") as partial:
        table.to_csv(partial, index=False)
    snapshot_figure(*first, out / "snapshots.png")
    animation(*first, out / "episode0.gif")
    summary = {
        "command": command
        or f"{__name__}.run({str(policies_dir)!r}, episodes={episodes}, seed={seed}, steps={steps}, "
        f"safety_radius={safety_radius})",
        "seed": seed,
        "episodes": episodes,
        "policy_steps": steps,
        "policies": {
            team: {"file": str(p.source), "model": p.model_name, "algorithm": p.algorithm, "frames": p.frames}
            for team, p in loaded.items()
        },
        "game": game,
        "intervention_tol": INTERVENTION_TOL,
        "wall_gap": WALL_GAP,
        "contact_radius": CONTACT_RADIUS,
        "traps": {simulator: trap_summary(table, simulator) for simulator in ("vmas", "robotarium")},
        "means": table.drop(columns="episode").mean().to_dict(),
        "versions": _versions(),
    }
    write_json(out / "summary.json", summary)
    return table


def trap_summary(table: pd.DataFrame, simulator: str) -> dict:
    """Fraction of evaders trapped and the median time to trap over the trapped ones (s)."""
    times = table.filter(like=f"{simulator}_trap_s_evader").to_numpy().ravel()
    trapped = times[~np.isnan(times)]
    return {
        "evaders": len(times),
        "trapped": len(trapped),
        "fraction_trapped": len(trapped) / len(times),
        "median_time_to_trap_s": float(np.median(trapped)) if len(trapped) else None,
        "games_ended": int(table[f"{simulator}_game_end_s"].notna().sum()),
    }


def transfer_row(policies_dir: Path, safety_radius: float, table: pd.DataFrame) -> dict:
    vmas, rps = (trap_summary(table, simulator) for simulator in ("vmas", "robotarium"))
    return {
        "policies": str(policies_dir),
        "safety_radius_m": safety_radius,
        "episodes": len(table),
        "vmas_fraction_trapped": vmas["fraction_trapped"],
        "vmas_median_time_to_trap_s": vmas["median_time_to_trap_s"],
        "vmas_games_ended": vmas["games_ended"],
        "rps_fraction_trapped": rps["fraction_trapped"],
        "rps_median_time_to_trap_s": rps["median_time_to_trap_s"],
        "rps_games_ended": rps["games_ended"],
        "vmas_catches_per_episode": float(table["vmas_catches"].mean()),
        "rps_catches_per_episode": float(table["robotarium_catches"].mean()),
        "rps_contacts_per_episode": float(table["robotarium_contacts"].mean()),
        "rps_min_pursuer_evader_m": float(table["min_pursuer_evader_m"].min()),
        "rps_collision_iterations": int(table["collision_iterations"].sum()),
    }


def export_submission(
    policies_dir: Path, out: Path, seed: int = 0, safety_radius: float = ROBOTARIUM_SAFETY_RADIUS
) -> Path:
    """A Robotarium submission folder: main.py, numpy_policy.py, the team weights and game.json
    (the obstacles and initial conditions of ``run(policies_dir, episodes=1, seed=seed)``)."""
    loaded = load_team_policies(Path(policies_dir))
    game, starts = game_config(loaded, 1, seed, loaded["pursuer"].task_config["max_steps"], safety_radius)
    episode, _ = episode_game(game, *starts[0], np.random.default_rng(seed))
    for team, policy in loaded.items():
        with atomic_path(out / f"{team}.npz") as partial:
            np.savez(partial, **policy_arrays(policy.policy, str(policy.source)))
    episode["source"] = {team: {"file": str(p.source), "frames": p.frames} for team, p in loaded.items()}
    write_json(out / GAME_FILE, episode)
    for source, name in ((Path(numpy_policy.__file__), "numpy_policy.py"), (TEMPLATE / "main.py", "main.py")):
        with atomic_path(out / name) as partial:
            shutil.copyfile(source, partial)
    return out


def default_out(quick: bool) -> Path:
    return RESULTS / ("quick" if quick else "")


def safety_radius_arg(text: str) -> float:
    try:
        return check_safety_radius(float(text))
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from error


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--policies", type=Path, nargs="+", required=True,
        help="policies/<algorithm>/<architecture> folders with pursuer.pt and evader.pt",
    )
    parser.add_argument(
        "--safety-radius", type=safety_radius_arg, nargs="+", default=[ROBOTARIUM_SAFETY_RADIUS],
        help=f"barrier certificate safety radii, m (default {ROBOTARIUM_SAFETY_RADIUS}, rps's; the authors ran {AUTHORS_SAFETY_RADIUS})",
    )
    parser.add_argument(
        "--episodes", type=int_at_least(1), default=None, help=f"episodes (default 20; {QUICK_EPISODES} with --quick)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--quick", action="store_true",
        help=f"{QUICK_STEPS} policy steps per episode instead of the task's, into {default_out(quick=True)}",
    )
    parser.add_argument("--out", type=Path, help=f"default {default_out(quick=False)} ({default_out(quick=True)} with --quick)")
    parser.add_argument(
        "--export", type=Path, default=None,
        help="write a Robotarium submission folder here (no evaluation; one --policies, one --safety-radius)",
    )
    parser.add_argument("--overwrite", action="store_true", help="replace the files of an earlier run")
    args = parser.parse_args(argv)
    if args.export is not None and (len(args.policies) > 1 or len(args.safety_radius) > 1):
        parser.error("--export writes one submission: give one --policies folder and one --safety-radius")
    out = args.export or args.out or default_out(args.quick)
    settings = [(folder, radius) for folder in args.policies for radius in args.safety_radius]
    destinations = [setting_folder(folder.resolve(), radius) for folder, radius in settings]
    repeated = sorted({str(d) for d in destinations if destinations.count(d) > 1})
    if args.export is None and repeated:
        parser.error(f"two settings would write the same folder {', '.join(repeated)}: give each policy folder and radius once")
    try:
        require_simulator()
        if args.export is not None:
            claim_output_dir(out, args.overwrite, SUBMISSION_FILES)
        else:
            claim_output_dir(out, args.overwrite, TABLE_FILES)
            for destination in destinations:
                claim_output_dir(out / destination, args.overwrite, RESULT_FILES)
    except (ModuleNotFoundError, OutputExistsError) as error:
        parser.error(str(error))
    if args.export is not None:
        print(f"wrote {export_submission(args.policies[0], out, args.seed, args.safety_radius[0])}")
        return
    episodes = args.episodes if args.episodes is not None else (QUICK_EPISODES if args.quick else 20)
    arguments = argv if argv is not None else sys.argv[1:]
    command = " ".join(["python -m", __spec__.name if __spec__ else __name__, *arguments])
    rows = []
    for (folder, radius), destination in zip(settings, destinations):
        table = run(folder, episodes, args.seed, QUICK_STEPS if args.quick else None, out / destination, command, radius)
        rows.append(transfer_row(folder, radius, table))
    transfer = pd.DataFrame(rows)
    with atomic_path(out / "transfer.csv") as partial:
        transfer.to_csv(partial, index=False)
    write_json(out / "transfer.json", {"command": command, "seed": args.seed, "episodes": episodes, "rows": rows, "versions": _versions()})
    print(transfer.to_string(index=False))
    print(f"wrote {out}/transfer.csv and, per setting, {', '.join(RESULT_FILES)}")


if __name__ == "__main__":
    main()
