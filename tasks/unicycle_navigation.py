"""The multi-robot navigation game of the paper's Section ``subsec:ilqr_results`` as a VMAS
scenario and BenchMARL task (``task=gaingain/unicycle_navigation``).

N robots (``n_agents``, default 7), one per team, drive unicycles, state x = [p_x, p_y, v, theta]
and control u = [acceleration, turn rate], with the explicit Euler step of the DP-iLQR baseline
(``dp_ilqr.unicycle_step``, dt = ``NavigationProblem.dt`` = 0.05) for K = ``max_steps`` = 100 steps.

Teams and groups. Every robot is its own team (its own cost J_i), but BenchMARL shares parameters
within a group, and the paper's policy is the same for every robot (the scalability test runs the
7-robot policy on 4 to 15 robots), so all robots form ONE group ``robots`` with shared parameters;
the rewards stay per robot.

Games. The task's ``game`` names a preset (``GAMES``); DP-iLQR, scoring and training all read it
through ``task_instance``:

- ``paper`` (the default; the paper's game and the authors' code): M = I, so the heading counts
  and the goal heading is 0; M_K = 100 M; starts and goals uniform in the square of side L = N
  centred on the origin, 2 m apart (``dp_ilqr.paper_instance``); every robot starts at rest with
  heading 0; controls bounded to |a| <= 1 m/s^2 and |omega| <= 1 rad/s (the authors' tanh).
- ``grid`` (the project's first game): M = diag(1, 1, 1, 0) (any final heading), starts and goals
  jittered on a grid of side L = 2 ceil(sqrt(N)) (``dp_ilqr.random_instance``), robots start
  facing their goal, |a| <= 3 m/s^2, |omega| <= 2 rad/s. Nearly linear-quadratic: DP-iLQR
  converges in 1-2 iterations.

Instances. ``instance_seeds`` picks the mode:

- an int or a list of ints: fixed instances, env e always plays ``instance_seeds[e % len]`` (for
  comparisons with DP-iLQR, the experiments evaluate on seeds >= 1_000_000);
- null: random mode for training, every reset draws each env's instance uniformly from the seeds
  0 .. ``random_pool_size`` - 1. The generator is a per-instance NumPy sampler; drawing from a
  bank made once keeps resets batched over envs.

Game cost of robot i, the J_i of ``NavigationProblem.agent_costs``: at every step k < K
(x_i - g_i)^T M (x_i - g_i) + u_i^T R u_i + sum_{j != i} C(d_ij), C(d) = beta (d - d_prox)^2 for
d < d_prox (0 else), and on the last step also the terminal (x_i(K) - g_i)^T M_K (...) and
sum_j C(d_ij(K)); R = I, d_prox = 0.5 and dt are NavigationProblem's, M and M_K the game's, and
beta is the task's ``proximity_weight`` (default 200, that of the public DP-iLQR code; see
NavigationProblem for why not 1e4). ``info["game_cost"]`` is this unscaled stage cost. The reward
is minus the stage cost over K L^2, so an episode's return is -J_i / (K L^2): minus the
normalised cost J_i / L^2 that the experiments report, per step. L^2 because quadratic costs grow
with squared distances, which grow as L^2 at constant density: rewards keep their scale for every
N. K because BenchMARL's PPO normalises neither rewards nor advantages and the critic's outputs
start of order 1: with returns of order 100 its fit had not begun after hundreds of steps.

Observation of robot i (a dict, so ``attention_gain`` picks its structured layout). It vanishes
at the goal (at rest), so a gain policy u = sum_p k^p x^p does too:

- ``own_state`` [4]: ``observation_frame: body`` (default; rotated by -theta_i) [R(p_i - g_i),
  v_i, e_i] = [forward and lateral position error, v_i, e_i] with e_i = theta_i - theta_g where
  the game weighs the heading (``paper``) and 0 where it does not (``grid``); ``world`` (the
  authors' input) x_i - g_i = [p_i - g_i, v_i, theta_i - theta_g];
- ``neighbour_states`` [N - 1, 4]: the other robots in index order relative to robot i,
  [R(p_j - p_i), R(v_j e(theta_j) - v_i e(theta_i))] (``body``) or x_j - x_i (``world``), zero
  beyond the communication radius;
- ``neighbour_mask`` [N - 1]: 1.0 where |p_j - p_i| <= ``comm_radius`` (r_comm = d_prox = 0.5);
- with ``observe_time``: ``own_features`` [1] = (K - k) / K, the time to go, which the gains may
  depend on but no gain multiplies (a time-invariant policy cannot plan for the terminal cost).

Controls are clamped by VMAS to the game's bounds; a tanh-squashed policy explores in proportion
to them. DP-iLQR plans are unconstrained (on the ``grid`` game's 20 evaluation instances of 7
robots they exceed 3 m/s^2 only in their first steps, 1-3 % of the controls).

``info`` per robot: ``game_cost`` (the unscaled stage cost), ``min_distance`` (to the nearest
other robot), ``goal_distance`` (|p_i - g_i|) and ``game_state`` (world frame: [p_i - g_i, p_i,
v_i, cos theta_i, sin theta_i, theta_i - theta_g]), after the step. As for the package's other tasks
(``tasks/registry.py``), BenchMARL also gets a global ``state``: every robot's ``game_state`` and
the elapsed fraction of the horizon, which centralised critics read (so BenchMARL's default MLP
critic works; the structured observations are for the policy). With one reward per robot, MAPPO
needs ``share_param_critic=False``: its shared critic gives the whole group one value.

VMAS agents only carry actions and draw the robots: they are immovable, non-colliding discs of
radius d_prox / 2 (two discs touch at d_prox), moved to the game state after every step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import torch
from torch import Tensor
from torchrl.envs import EnvBase, StepCounter, Transform
from vmas.simulator.core import Agent, Sphere, World
from vmas.simulator.dynamics.static import Static
from vmas.simulator.scenario import BaseScenario
from vmas.simulator.utils import Color

from benchmarl_gaingain.baselines.dp_ilqr import (
    DTYPE,
    NavigationProblem,
    paper_instance,
    random_instance,
    unicycle_step,
)
from benchmarl_gaingain.tasks.registry import GainGainClass, PackageTask, STEP_COUNT, TeamState

GROUP = "robots"


@dataclass(frozen=True)
class NavigationGame:
    """A named setting of the game (the task's ``game``): where instances come from (and with
    them the weights M, M_K, R) and the control bounds."""

    instance: Callable[..., tuple[NavigationProblem, float]]  # (n_agents, seed, **options)
    max_acceleration: float  # |a| bound, m/s^2
    max_turn_rate: float  # |omega| bound, rad/s

    @property
    def control_bounds(self) -> tuple[float, float]:
        """The bound of each control, in the action's order (acceleration, turn rate)."""
        return self.max_acceleration, self.max_turn_rate


GAMES = {
    # The paper's game and the authors' code: M = I (heading 0 at the goal), M_K = 100 I,
    # uniform starts and goals in a square of side N, heading 0, tanh-bounded controls (+-1).
    "paper": NavigationGame(paper_instance, max_acceleration=1.0, max_turn_rate=1.0),
    # The project's first game: any final heading (M = diag(1, 1, 1, 0)), a grid arena of side
    # 2 ceil(sqrt N), robots facing their goal, wider bounds. Nearly linear-quadratic: DP-iLQR
    # converges in 1-2 iterations.
    "grid": NavigationGame(random_instance, max_acceleration=3.0, max_turn_rate=2.0),
}
OBSERVATION_FRAMES = ("body", "world")


def observation_options(observation_frame: str, problem: NavigationProblem) -> dict[str, bool]:
    """``observe``'s options for a task's ``observation_frame`` on a game: the body frame, and
    the heading error in it where the game's cost weighs the heading."""
    if observation_frame not in OBSERVATION_FRAMES:
        raise ValueError(
            f"unicycle_navigation observation_frame={observation_frame!r}: expected one of {list(OBSERVATION_FRAMES)}"
        )
    return {"body_frame": observation_frame == "body", "heading_error": bool(problem.M[3, 3] > 0)}


def navigation_game(name: str) -> NavigationGame:
    if name not in GAMES:
        raise ValueError(f"unicycle_navigation game={name!r}: expected one of {sorted(GAMES)}")
    return GAMES[name]


def task_instance(config: dict, seed: int) -> tuple[NavigationProblem, float]:
    """Instance ``seed`` of the game a task config plays (its game, robots, horizon and
    proximity weight), as the scenario builds it: (problem, arena side)."""
    return navigation_game(config["game"]).instance(
        config["n_agents"], seed, horizon=config["max_steps"], beta=config["proximity_weight"]
    )


def robot_names(n_agents: int) -> list[str]:
    return [f"robot_{i}" for i in range(n_agents)]


def _body_frame(vectors: Tensor, heading: Tensor) -> Tensor:
    """World vectors [..., 2] in the frame of unit headings [..., 2] (rotation by -theta)."""
    cos, sin = heading[..., 0], heading[..., 1]
    x, y = vectors[..., 0], vectors[..., 1]
    return torch.stack((cos * x + sin * y, cos * y - sin * x), dim=-1)


def other_robots(n_agents: int, device=None) -> Tensor:
    """[N, N - 1]: row i lists the robots other than i in index order (robot i's neighbour slots)."""
    everyone = torch.arange(n_agents, device=device)
    return everyone.expand(n_agents, -1)[everyone[:, None] != everyone].view(n_agents, -1)


def observe(
    state: Tensor, goals: Tensor, comm_radius: float, body_frame: bool = True, heading_error: bool = False
) -> dict[str, Tensor]:
    """Every robot's observation (module docstring) from states and goals [B, N, 4], in each
    robot's body frame or (``body_frame=False``) as differences of world-frame states. With
    ``heading_error`` the body frame's own state ends with theta - theta_g in place of its
    lateral velocity (always 0); the world frame's always does."""
    others = other_robots(state.shape[-2], state.device)
    position = state[..., :2]
    offsets = position[..., others, :] - position.unsqueeze(-2)  # [B, N, N - 1, 2]
    linked = torch.linalg.vector_norm(offsets, dim=-1) <= comm_radius  # [B, N, N - 1]
    if body_frame:
        speed, theta = state[..., 2:3], state[..., 3]
        heading = torch.stack((torch.cos(theta), torch.sin(theta)), dim=-1)  # [B, N, 2]
        velocity = speed * heading
        own = torch.cat((_body_frame(position - goals[..., :2], heading), _body_frame(velocity, heading)), -1)
        if heading_error:
            own = torch.cat((own[..., :3], (state[..., 3:] - goals[..., 3:])), -1)
        relative_velocity = velocity[..., others, :] - velocity.unsqueeze(-2)
        frame = heading.unsqueeze(-2)
        neighbours = torch.cat((_body_frame(offsets, frame), _body_frame(relative_velocity, frame)), -1)
    else:
        own = state - goals
        neighbours = state[..., others, :] - state.unsqueeze(-2)
    return {
        "own_state": own.float(),
        "neighbour_states": torch.where(linked.unsqueeze(-1), neighbours, 0.0).float(),
        "neighbour_mask": linked.float(),
    }


def time_to_go(time: Tensor, horizon: int, n_agents: int) -> Tensor:
    """(K - k) / K per env, as every robot's ``own_features`` [B, N, 1], for step counts [B]."""
    return ((horizon - time) / horizon).float()[:, None, None].expand(-1, n_agents, 1)


def nearest_distances(problem: NavigationProblem, states: Tensor) -> Tensor:
    """Distance of every robot to its nearest other robot, [..., N], for states [..., N, 4]."""
    distances = problem.pair_distances(states)  # [..., N, N]
    itself = torch.eye(distances.shape[-1], dtype=torch.bool, device=distances.device)
    return torch.where(itself, torch.inf, distances).amin(-1)


def game_state(state: Tensor, goals: Tensor) -> Tensor:
    """[p - g, p, v, cos theta, sin theta, theta - theta_g] per robot, [..., N, 8], in the world
    frame (the heading error last: the paper's cost weighs it)."""
    theta = state[..., 3:]
    return torch.cat(
        (state[..., :2] - goals[..., :2], state[..., :3], torch.cos(theta), torch.sin(theta), theta - goals[..., 3:]),
        -1,
    )


def _quadratic(v: Tensor, weight: Tensor) -> Tensor:
    return torch.einsum("...i,ij,...j->...", v, weight, v)


def proximity_costs(problem: NavigationProblem, state: Tensor) -> Tensor:
    """sum_{j != i} C(d_ij) per robot, [B, N], for states [B, N, 4]."""
    distances = problem.pair_distances(state)  # [B, N, N]
    others = ~torch.eye(state.shape[-2], dtype=torch.bool, device=state.device)
    penetration = torch.clamp(problem.d_prox - distances, min=0.0)
    return problem.beta * (penetration.square() * others).sum(dim=-1)


class UnicycleNavigationScenario(BaseScenario):
    def make_world(
        self,
        batch_dim: int,
        device: torch.device,
        game: str = "paper",
        horizon: int = 100,
        n_agents: int = 7,
        instance_seeds: int | Sequence[int] | None = None,
        random_pool_size: int = 4096,
        comm_radius: float = 0.5,
        proximity_weight: float = NavigationProblem.beta,
        observe_time: bool = False,
        observation_frame: str = "body",
    ) -> World:
        self.game = navigation_game(game)
        if not isinstance(observe_time, bool):
            raise ValueError(f"unicycle_navigation observe_time={observe_time!r}: expected true or false")
        self.observe_time = observe_time
        if n_agents < 2:
            raise ValueError(f"unicycle_navigation n_agents={n_agents!r}: expected at least 2 robots")
        if not comm_radius >= 0:
            raise ValueError(f"unicycle_navigation comm_radius={comm_radius!r}: expected a distance >= 0")
        if not proximity_weight >= 0:
            raise ValueError(f"unicycle_navigation proximity_weight={proximity_weight!r}: expected a weight >= 0")
        self.random_mode = instance_seeds is None
        if self.random_mode:
            if random_pool_size < 1:
                raise ValueError(f"unicycle_navigation random_pool_size={random_pool_size!r}: expected >= 1")
            seeds = range(random_pool_size)
        else:
            seeds = [instance_seeds] if isinstance(instance_seeds, int) else list(instance_seeds)
            if not seeds:
                raise ValueError("unicycle_navigation instance_seeds=[]: expected a seed, a list of seeds or null")
        problems, sides = zip(
            *(self.game.instance(n_agents, seed, horizon=horizon, beta=proximity_weight) for seed in seeds)
        )
        self.bank_starts = torch.stack([p.x0 for p in problems]).to(device)  # [I, N, 4]
        self.bank_goals = torch.stack([p.goals for p in problems]).to(device)
        self.arena_side = sides[0]  # the same for every instance of N robots
        # The game's weights, d_prox, beta and dt: those of the instances DP-iLQR solves.
        self.problem = problems[0]
        self.observation_options = observation_options(observation_frame, self.problem)
        self.horizon = horizon
        self.n_agents = n_agents
        self.comm_radius = comm_radius
        self.reward_scale = 1.0 / (horizon * self.arena_side**2)
        # VMAS shows at least +-viewer_zoom^2 around the origin (more if the robots are further out).
        self.viewer_zoom = math.sqrt(0.5 * self.arena_side + self.problem.d_prox)

        world = World(batch_dim, device, substeps=1)
        for name in robot_names(n_agents):
            world.add_agent(
                Agent(
                    name=name,
                    shape=Sphere(radius=0.5 * self.problem.d_prox),
                    movable=False,
                    collide=False,
                    dynamics=Static(),
                    action_size=2,
                    u_range=list(self.game.control_bounds),
                    color=Color.GRAY,
                )
            )
        self.agent_index = {agent.name: i for i, agent in enumerate(world.agents)}

        def game_tensor(*shape) -> Tensor:
            return torch.zeros(batch_dim, *shape, dtype=DTYPE, device=device)

        self.instance = torch.arange(batch_dim, device=device) % len(seeds)  # bank index per env
        self.state, self.goals = game_tensor(n_agents, 4), game_tensor(n_agents, 4)
        self.stage_cost = game_tensor(n_agents)  # unscaled, of the last step
        self.time = torch.zeros(batch_dim, dtype=torch.long, device=device)
        self._view = None
        return world

    def reset_world_at(self, env_index: int | None = None):
        envs = slice(None) if env_index is None else env_index
        if self.random_mode:
            shape = self.instance[envs].shape
            self.instance[envs] = torch.randint(len(self.bank_starts), shape, device=self.world.device)
        self.state[envs] = self.bank_starts[self.instance[envs]]
        self.goals[envs] = self.bank_goals[self.instance[envs]]
        self.stage_cost[envs] = 0.0
        self.time[envs] = 0
        self._state_changed()

    def pre_step(self):
        control = torch.stack([agent.action.u for agent in self.world.agents], dim=1).to(DTYPE)  # [B, N, 2]
        problem = self.problem
        cost = (
            _quadratic(self.state - self.goals, problem.M)
            + _quadratic(control, problem.R)
            + proximity_costs(problem, self.state)
        )
        self.state = unicycle_step(self.state, control, problem.dt)
        self.time = self.time + 1
        terminal = _quadratic(self.state - self.goals, problem.M_terminal) + proximity_costs(problem, self.state)
        self.stage_cost = cost + torch.where((self.time == self.horizon).unsqueeze(-1), terminal, 0.0)
        self._state_changed()

    def _state_changed(self):
        self._view = None
        # VMAS draws every agent from its own body state; nothing else reads these positions.
        positions = self.state[..., :2].float()
        for i, agent in enumerate(self.world.agents):
            agent.set_pos(positions[:, i], batch_index=None)

    def _step_view(self) -> dict[str, Tensor]:
        # Built once per step for every robot, then sliced: VMAS asks agent by agent.
        if self._view is None:
            self._view = {
                **observe(self.state, self.goals, self.comm_radius, **self.observation_options),
                "min_distance": nearest_distances(self.problem, self.state).float(),
                "goal_distance": torch.linalg.vector_norm(self.state[..., :2] - self.goals[..., :2], dim=-1).float(),
                "game_state": game_state(self.state, self.goals).float(),
            }
            if self.observe_time:  # a feature the gains may depend on but no gain multiplies
                self._view["own_features"] = time_to_go(self.time, self.horizon, self.n_agents)
        return self._view

    def observation(self, agent: Agent) -> dict[str, Tensor]:
        view, i = self._step_view(), self.agent_index[agent.name]
        keys = ("own_state", "neighbour_states", "neighbour_mask", *(("own_features",) if self.observe_time else ()))
        return {key: view[key][:, i] for key in keys}

    def reward(self, agent: Agent) -> Tensor:
        return (-self.reward_scale * self.stage_cost[:, self.agent_index[agent.name]]).float()

    def done(self) -> Tensor:
        return self.time >= self.horizon

    def info(self, agent: Agent) -> dict[str, Tensor]:
        view, i = self._step_view(), self.agent_index[agent.name]
        return {
            "game_cost": self.stage_cost[:, i].float(),
            "min_distance": view["min_distance"][:, i],
            "goal_distance": view["goal_distance"][:, i],
            "game_state": view["game_state"][:, i],
        }

    def extra_render(self, env_index: int = 0):
        from vmas.simulator import rendering

        marks = []
        for goal in self.goals[env_index, :, :2].tolist():
            mark = rendering.make_circle(radius=0.05)
            transform = rendering.Transform()
            transform.set_translation(*goal)
            mark.add_attr(transform)
            mark.set_color(*Color.RED.value)
            marks.append(mark)
        return marks


class UnicycleNavigationClass(GainGainClass):
    """The package's task class (specs with a global ``state``) for our scenario object, with every
    robot in the group ``robots``."""

    TRANSFORM_KEYS = ()  # its TeamState reads the game states as they are

    def make_scenario(self) -> "UnicycleNavigationScenario":
        return UnicycleNavigationScenario()

    def vmas_kwargs(self) -> dict:
        kwargs = super().vmas_kwargs()
        kwargs["group_map"] = {GROUP: robot_names(kwargs["n_agents"])}
        return kwargs

    def get_env_transforms(self, env: EnvBase) -> list[Transform]:
        game_states = (GROUP, "info", "game_state")
        return [StepCounter(step_count_key=STEP_COUNT), TeamState(game_states, self.config["max_steps"])]

    def has_render(self, env: EnvBase) -> bool:
        return True  # the robots' bodies follow the game state


class UnicycleNavigationTask(PackageTask):
    """``gaingain/unicycle_navigation``; config in ``conf/task/gaingain/unicycle_navigation.yaml``."""

    UNICYCLE_NAVIGATION = None

    @staticmethod
    def associated_class():
        return UnicycleNavigationClass


TASK_NAME = f"{UnicycleNavigationTask.env_name()}/unicycle_navigation"
TASKS = {TASK_NAME: UnicycleNavigationTask.UNICYCLE_NAVIGATION}
