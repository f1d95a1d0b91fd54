"""The trained 3v3 game on Robotarium robots, in numpy only.

This module is copied verbatim into the exported Robotarium submission, so it imports nothing
but numpy and the standard library: no torch, no BenchMARL, and ``rps`` only inside
``robotarium_loop``, so that the forward pass runs without it.

It holds:

- ``NumpyPolicy``: one team's deterministic BenchMARL MAPPO policy with the attention-gain
  actor, from the arrays exported by ``robotarium.policy_arrays``. The attention gain of
  ``models/attention_gain.py`` (decentralised actor on an entity layout: tokens gathered from
  the observation, neighbour mask, W self-attention layers, u = sum_p k^{l,p} x^p) gives the
  loc of BenchMARL's TanhNormal; its deterministic sample is tanh(loc), clamped as torchrl's
  SafeTanhTransform does, mapped affinely onto the action bounds.
- ``observations``: the 33-dim observation of ``tasks/simple_tag_3v3.py``, from positions and
  velocities in the training frame.
- ``ArenaMap``, ``TeamDynamics`` and ``GameController``: from the physical Robotarium frame to
  the 2 x 2 m training frame and back, and VMAS's point-mass step that turns a policy action
  into the velocity the robot is commanded.
- ``TrapRule`` and ``TrapMonitor``: the capture robots that the barrier certificate keeps
  apart can make (a pursuer close and the evader unable to move as commanded), judged after
  every policy step, in rps and on VMAS rollouts alike.
- ``GameLoop``: the Robotarium control loop (policy every ``steps_per_action`` iterations,
  barrier certificate and unicycle projection every iteration), which ends the game when every
  evader is trapped.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, Mapping, Tuple

import numpy as np

# torch.nn activation classes (instantiated with their defaults) by class name.
ACTIVATIONS: Dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "Tanh": np.tanh,
    "ReLU": lambda x: np.maximum(x, 0.0),
    "LeakyReLU": lambda x: np.where(x >= 0, x, 0.01 * x),
    "ELU": lambda x: np.where(x > 0, x, np.expm1(np.minimum(x, 0.0))),
    "Sigmoid": lambda x: 0.5 * (1.0 + np.tanh(0.5 * x)),
    "SiLU": lambda x: x * 0.5 * (1.0 + np.tanh(0.5 * x)),
    "Identity": lambda x: x,
}

# torchrl's SafeTanhTransform clamps tanh to +-(1 - resolution of the dtype); policies run in float32.
TANH_LIMIT = 1.0 - float(np.finfo(np.float32).resolution)

GAME_FILE = "game.json"


def _softmax(logits: np.ndarray) -> np.ndarray:
    shifted = np.exp(logits - logits.max(axis=-1, keepdims=True))
    return shifted / shifted.sum(axis=-1, keepdims=True)


def _affine(x: np.ndarray, weight: np.ndarray, bias: np.ndarray) -> np.ndarray:
    # weight [n_sets, in, out] with n_sets 1 (team-shared) or n_agents; x [..., n_agents, tokens, in]
    return x @ weight + bias[:, None, :]


class NumpyPolicy:
    """A team's deterministic policy: observations [..., n_agents, obs] -> actions [..., n_agents, U]."""

    def __init__(self, arrays: Mapping[str, np.ndarray]):
        self.gather_index = np.asarray(arrays["gather_index"], dtype=np.int64)
        self.flag_index = np.asarray(arrays["flag_index"], dtype=np.int64)
        self.type_codes = np.asarray(arrays["type_codes"], dtype=np.float64)
        self.n_tokens, self.state_dim = len(self.flag_index), int(arrays["state_dim"])
        radius = float(arrays["comm_radius"])
        self.comm_radius = None if np.isnan(radius) else radius
        self.beta, self.chi, self.psi = (ACTIVATIONS[str(name)] for name in arrays["activations"])
        self.layers = [
            tuple(
                np.asarray(arrays[f"layer{i}_{name}"], dtype=np.float64)
                for name in ("qkv_w", "qkv_b", "out_w", "out_b")
            )
            for i in range(int(arrays["n_layers"]))
        ]
        self.action_dim = self.layers[-1][2].shape[-1] // self.state_dim
        low, high = (np.asarray(arrays[k], dtype=np.float64) for k in ("action_low", "action_high"))
        self.action_mid, self.action_half = (high + low) / 2, (high - low) / 2

    @classmethod
    def load(cls, path: Path) -> "NumpyPolicy":
        with np.load(path) as arrays:
            return cls(dict(arrays))

    def _tokens(self, obs: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        # Index obs_size reads a padded 0, obs_size + 1 a padded 1 (EntityLayout's convention).
        batch = obs.shape[:-1]
        padded = np.concatenate([obs, np.zeros((*batch, 1)), np.ones((*batch, 1))], axis=-1)
        state = padded[..., self.gather_index].reshape(*batch, self.n_tokens, self.state_dim)
        visible = padded[..., self.flag_index] > 0.5
        distance = np.linalg.norm(state[..., :2], axis=-1)
        distance[..., 0] = 0.0  # token 0 is the agent itself
        neighbours = visible if self.comm_radius is None else visible & (distance <= self.comm_radius)
        # The decentralised actor appends an "own token" flag, 1 on every token of its own observation.
        features = np.concatenate(
            [
                state,
                np.broadcast_to(self.type_codes, (*batch, *self.type_codes.shape)),
                np.ones((*batch, self.n_tokens, 1)),
            ],
            axis=-1,
        )
        keep = neighbours[..., None]
        return np.where(keep, state, 0.0), np.where(keep, features, 0.0), neighbours

    def loc(self, obs: np.ndarray) -> np.ndarray:
        """The attention-gain feedback u^l = sum_p k^{l,p} x^p (BenchMARL's loc)."""
        state, x, neighbours = self._tokens(np.asarray(obs, dtype=np.float64))
        for index, (qkv_w, qkv_b, out_w, out_b) in enumerate(self.layers):
            query, key, value = np.split(self.beta(_affine(x, qkv_w, qkv_b)), 3, axis=-1)
            logits = (query @ np.swapaxes(key, -1, -2)) * query.shape[-1] ** -0.5
            weights = _softmax(np.where(neighbours[..., None, :], logits, -np.inf))
            x = _affine(self.chi(weights @ value), out_w, out_b)
            if index < len(self.layers) - 1:  # the last layer is linear
                x = self.psi(x)
        gains = x.reshape(*x.shape[:-1], self.action_dim, self.state_dim)
        terms = np.einsum("...tux,...tx->...tu", gains, state)
        return np.where(neighbours[..., None], terms, 0.0).sum(axis=-2)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """TanhNormal's deterministic sample: the transforms applied to the Normal's mean."""
        return self.action_mid + self.action_half * np.clip(np.tanh(self.loc(obs)), -TANH_LIMIT, TANH_LIMIT)


def observations(
    positions: np.ndarray, velocities: np.ndarray, obstacles: np.ndarray, n_pursuers: int, radius: float
) -> np.ndarray:
    """Every agent's ``simple_tag_3v3`` observation, [n_agents, 4 + 2 O + 5 (n_agents - 1)].

    positions, velocities: [n_agents, 2] in world order (pursuers first), training frame;
    obstacles: [O, 2] centres.
    """
    n_agents = len(positions)
    is_pursuer = np.arange(n_agents) < n_pursuers
    rows = []
    for agent in range(n_agents):
        others = np.arange(n_agents) != agent
        relative = positions[others] - positions[agent]
        # Only evaders' velocities are observed.
        velocity = np.where(is_pursuer[others, None], 0.0, velocities[others])
        visible = np.linalg.norm(relative, axis=-1, keepdims=True) <= radius
        block = np.concatenate([relative, velocity, np.ones_like(relative[:, :1])], -1)
        block = np.where(visible, block, 0.0)
        rows.append(
            np.concatenate(
                [velocities[agent], positions[agent], (obstacles - positions[agent]).ravel(), block.ravel()]
            )
        )
    return np.stack(rows)


@dataclass(frozen=True)
class ArenaMap:
    """Training frame (VMAS, metres, seconds) <-> Robotarium frame.

    Positions: p_physical = scale * p_training, the same scale on both axes, so that distances
    (the catch and observation radii, the trap distance) mean the same in every direction; the
    training arena [-training_bound, training_bound]^2 is centred on the Robotarium's origin.
    Time: one training second lasts ``time_dilation`` physical seconds, so
    v_physical = scale * v_training / time_dilation.
    """

    scale: float
    time_dilation: float
    training_bound: float

    @classmethod
    def from_config(cls, arena: Mapping) -> "ArenaMap":
        return cls(float(arena["scale"]), arena["time_dilation"], arena["training_bound"])

    def to_physical(self, positions: np.ndarray) -> np.ndarray:
        return positions * self.scale

    def to_training(self, positions: np.ndarray) -> np.ndarray:
        return positions / self.scale

    def velocity_to_physical(self, velocities: np.ndarray) -> np.ndarray:
        return velocities * self.scale / self.time_dilation

    def velocity_to_training(self, velocities: np.ndarray) -> np.ndarray:
        return velocities * self.time_dilation / self.scale

    def half_extent(self) -> float:
        """Half the side of the training arena's image on the Robotarium (m)."""
        return self.training_bound * self.scale


@dataclass(frozen=True)
class TeamDynamics:
    """VMAS's holonomic point mass: force = u_multiplier * action; per step of ``dt``, the
    velocity is first damped by (1 - drag), then integrated over ``substeps`` semi-implicit
    Euler substeps and norm-clamped to ``max_speed`` after each (World._integrate_state)."""

    u_multiplier: float
    max_speed: float
    mass: float
    drag: float
    dt: float
    substeps: int

    def next_velocity(self, velocity: np.ndarray, action: np.ndarray) -> np.ndarray:
        """The velocity VMAS gives an agent at the end of one step (walls and collisions aside)."""
        velocity = velocity * (1.0 - self.drag)
        increment = action * self.u_multiplier / self.mass * (self.dt / self.substeps)
        for _ in range(self.substeps):
            velocity = velocity + increment
            norm = np.linalg.norm(velocity, axis=-1, keepdims=True)
            clamped = velocity / np.maximum(norm, 1e-12) * self.max_speed
            velocity = np.where(norm > self.max_speed, clamped, velocity)
        return velocity


class GameController:
    """Robots' control points -> holonomic velocity commands, through virtual VMAS bodies.

    Each robot tracks a virtual VMAS agent: the policy acts on the robot's measured position
    and on the virtual agent's velocity, which VMAS's point-mass step (``TeamDynamics``)
    advances from the action; that velocity, in m/s on the Robotarium, is the command. As in
    VMAS, where the arena wall clamps positions but leaves velocities alone, an agent held
    back (here by the barrier certificate) keeps the velocity it is pushing with.
    """

    def __init__(
        self,
        pursuer: NumpyPolicy,
        evader: NumpyPolicy,
        dynamics: Mapping[str, TeamDynamics],
        arena: ArenaMap,
        obstacles: np.ndarray,
        observation_radius: float,
        n_pursuers: int,
    ):
        self.pursuer, self.evader = pursuer, evader
        self.dynamics = dynamics
        self.arena = arena
        self.obstacles = np.asarray(obstacles, dtype=np.float64)  # training frame
        self.observation_radius = observation_radius
        self.n_pursuers = n_pursuers
        self.velocity = None  # the virtual agents' velocities, training frame; VMAS starts at rest

    @classmethod
    def from_config(cls, game: Mapping, pursuer: NumpyPolicy, evader: NumpyPolicy) -> "GameController":
        return cls(
            pursuer,
            evader,
            {team: TeamDynamics(**values) for team, values in game["dynamics"].items()},
            ArenaMap.from_config(game["arena"]),
            np.asarray(game["obstacles"]),
            game["observation_radius"],
            game["n_pursuers"],
        )

    def actions(self, positions: np.ndarray, velocities: np.ndarray) -> np.ndarray:
        """Both teams' actions [n_agents, 2] from training-frame states."""
        obs = observations(positions, velocities, self.obstacles, self.n_pursuers, self.observation_radius)
        return np.concatenate([self.pursuer(obs[: self.n_pursuers]), self.evader(obs[self.n_pursuers :])])

    def command(self, points: np.ndarray) -> np.ndarray:
        """One policy step: control points [n_agents, 2] -> velocity commands [n_agents, 2], both physical."""
        positions = self.arena.to_training(points)
        if self.velocity is None:
            self.velocity = np.zeros_like(positions)
        actions = self.actions(positions, self.velocity)
        teams = {"pursuer": slice(0, self.n_pursuers), "evader": slice(self.n_pursuers, None)}
        self.velocity = np.concatenate(
            [
                self.dynamics[team].next_velocity(self.velocity[rows], actions[rows])
                for team, rows in teams.items()
            ]
        )
        return self.arena.velocity_to_physical(self.velocity)


@dataclass(frozen=True)
class TrapRule:
    """When an evader counts as captured by robots that cannot touch it.

    The barrier certificate keeps robots ``safety_radius`` apart, so the game's 0.125 m catch
    cannot happen on the Robotarium. An evader is *trapped* once, for the whole
    ``hold_time`` (physical seconds), some pursuer is within ``distance`` (physical metres,
    between control points) of it and it moves at less than ``speed_fraction`` of the speed it
    is commanded: it pushes but cannot get away. The state is sampled at the end of every
    policy step, in VMAS and in rps alike, so ``hold_time`` is rounded up to whole steps.
    """

    distance: float
    speed_fraction: float
    hold_time: float

    @classmethod
    def from_config(cls, trap: Mapping) -> "TrapRule":
        return cls(float(trap["distance"]), float(trap["speed_fraction"]), float(trap["hold_time"]))


class TrapMonitor:
    """Applies a ``TrapRule`` step by step; ``trapped_at`` holds each evader's time to trap
    (physical seconds from the start; NaN while free), counted once per evader."""

    def __init__(self, rule: TrapRule, n_pursuers: int, n_evaders: int, step_period: float):
        if step_period <= 0:
            raise ValueError(f"step_period must be > 0 s; got {step_period}")
        self.rule, self.n_pursuers, self.step_period = rule, n_pursuers, step_period
        # The 1e-9 keeps an exact multiple of the period from rounding up one more step.
        self.hold_steps = max(1, math.ceil(rule.hold_time / step_period - 1e-9))
        self.streak = np.zeros(n_evaders, dtype=np.int64)
        self.trapped_at = np.full(n_evaders, np.nan)
        self.steps = 0

    @classmethod
    def for_game(cls, game: Mapping, n_robots: int) -> "TrapMonitor":
        """The monitor of a game config: judged once per policy step, on its physical clock."""
        n_pursuers = game["n_pursuers"]
        period = game["steps_per_action"] * game["time_step"]
        return cls(TrapRule.from_config(game["trap"]), n_pursuers, n_robots - n_pursuers, period)

    def update(self, previous: np.ndarray, current: np.ndarray, commanded: np.ndarray) -> bool:
        """One policy step: control points [N, 2] at its start and end and the velocity commanded
        over it [N, 2], all physical (m, m/s), pursuers first. Returns whether every evader is trapped."""
        self.steps += 1
        evaders = slice(self.n_pursuers, None)
        gap = np.linalg.norm(current[evaders, None] - current[None, : self.n_pursuers], axis=-1).min(axis=-1)
        moved = np.linalg.norm(current[evaders] - previous[evaders], axis=-1) / self.step_period
        pushed = self.rule.speed_fraction * np.linalg.norm(commanded[evaders], axis=-1)
        held = (gap <= self.rule.distance) & (moved < pushed)
        self.streak = np.where(held, self.streak + 1, 0)
        newly = (self.streak >= self.hold_steps) & np.isnan(self.trapped_at)
        self.trapped_at[newly] = self.steps * self.step_period
        return self.game_over()

    def game_over(self) -> bool:
        return bool((~np.isnan(self.trapped_at)).all())


def limit_wheel_speeds(
    dxu: np.ndarray, wheel_radius: float, base_length: float, max_wheel_velocity: float
) -> np.ndarray:
    """Scales each robot's (v, w) so that both wheels stay within their limit, keeping the
    curvature of the path (the simulator would only count the excess as an actuator error)."""
    turn = base_length * dxu[1]
    wheels = np.abs(np.stack([2 * dxu[0] - turn, 2 * dxu[0] + turn])) / (2 * wheel_radius)
    return dxu * np.minimum(1.0, max_wheel_velocity / np.maximum(wheels.max(axis=0), 1e-12))


@dataclass
class Trace:
    poses: np.ndarray  # [iterations + 1, 3, N] robot poses, before each iteration and at the end
    points: np.ndarray  # [iterations + 1, 2, N] control points (the holonomic agents)
    command_change: np.ndarray  # [iterations, N] how far the certificate moved each command (m/s)
    trapped_at: np.ndarray  # [n_evaders] time to trap (s), NaN if never trapped


class GameLoop:
    """The Robotarium loop: every ``steps_per_action`` iterations the policies act on the
    control points (the near-identity projection's points); every iteration the held command
    goes through the barrier certificate and the projection to unicycle commands, as on the
    Robotarium. At the end of every policy step ``monitor`` judges the traps; the game ends
    when every evader is trapped or after the given iterations."""

    def __init__(
        self,
        robotarium,
        controller: GameController,
        si_to_uni: Callable,
        uni_to_si: Callable,
        certificate: Callable,
        steps_per_action: int,
        monitor: TrapMonitor,
    ):
        self.robotarium = robotarium
        self.controller = controller
        self.si_to_uni, self.uni_to_si, self.certificate = si_to_uni, uni_to_si, certificate
        self.steps_per_action = steps_per_action
        self.monitor = monitor

    def run(self, iterations: int) -> Trace:
        r = self.robotarium
        ids = np.arange(r.number_of_robots)
        poses, points, changes = [], [], []
        step_start = command = None
        for iteration in range(iterations):
            pose = r.get_poses().copy()
            point = self.uni_to_si(pose)
            poses.append(pose)
            points.append(point)
            if iteration % self.steps_per_action == 0:
                if step_start is not None and self.monitor.update(step_start.T, point.T, command.T):
                    break
                step_start = point
                command = self.controller.command(point.T).T
            # The certificate rescales its input in place.
            certified = self.certificate(command.copy(), point)
            changes.append(np.linalg.norm(certified - command, axis=0))
            dxu = limit_wheel_speeds(
                self.si_to_uni(certified, pose), r.wheel_radius, r.base_length, r.max_wheel_velocity
            )
            r.set_velocities(ids, dxu)
            r.step()
        else:
            final = r.get_poses().copy()
            poses.append(final)
            points.append(self.uni_to_si(final))
            if len(changes) % self.steps_per_action == 0 and step_start is not None:
                self.monitor.update(step_start.T, points[-1].T, command.T)
        return Trace(np.stack(poses), np.stack(points), np.stack(changes), self.monitor.trapped_at.copy())


def robotarium_loop(game: Mapping, controller: GameController, show_figure: bool) -> GameLoop:
    """The game on rps's Robotarium, with the game's certificate and projection settings."""
    # rps is imported here so that the forward pass (and its tests) needs numpy only.
    import rps.robotarium as robotarium
    from rps.utilities.barrier_certificates import create_single_integrator_barrier_certificate_with_boundary
    from rps.utilities.transformations import create_si_to_uni_mapping

    robots = robotarium.Robotarium(
        number_of_robots=len(game["initial_conditions"][0]),
        show_figure=show_figure,
        sim_in_real_time=show_figure,
        initial_conditions=np.array(game["initial_conditions"], dtype=np.float64),
    )
    si_to_uni, uni_to_si = create_si_to_uni_mapping(
        projection_distance=game["projection_distance"], angular_velocity_limit=game["angular_velocity_limit"]
    )
    certificate = create_single_integrator_barrier_certificate_with_boundary(
        boundary_points=np.array(game["boundary_points"], dtype=np.float64), **game["barrier"]
    )
    monitor = TrapMonitor.for_game(game, n_robots=len(game["initial_conditions"][0]))
    return GameLoop(robots, controller, si_to_uni, uni_to_si, certificate, game["steps_per_action"], monitor)


def load_game(folder: Path) -> Tuple[dict, GameController]:
    """The exported game of a submission folder: its ``game.json`` and the controller."""
    game = json.loads((Path(folder) / GAME_FILE).read_text())
    policies = {team: NumpyPolicy.load(Path(folder) / f"{team}.npz") for team in ("pursuer", "evader")}
    return game, GameController.from_config(game, policies["pursuer"], policies["evader"])
