"""A multi-team perimeter-defence game (after the paper's Fig. 1) as a VMAS scenario, and its
BenchMARL task ``task=gaingain/perimeter_defence``.

A protected disc of radius ``protected_radius`` (R_p, 0.5 m) sits at the origin of a square arena
[-``arena_bound``, ``arena_bound``]^2 (3 m; VMAS clamps positions to it). Two to six teams play it;
a team's *role* is the first word of its name (``attacker``, ``defender``, ``patroller``,
``scout``), so ``attacker``, ``attacker_heavy`` and ``attacker_fast`` are three attacker teams.
Every team is one BenchMARL group (agents ``<team>_<index>``, an explicit ``group_map``), with its
own reward and, in BenchMARL, its own policy parameters. The game needs at least one attacker and
one defender team. Roles:

- attackers spawn outside (radius uniform in their ``spawn_radius`` range, angle uniform) and
  score a *breach* by entering the disc (|p| <= R_p), after which they respawn outside;
- defenders start near the perimeter; an *interception* is an attacker within
  ``capture_radius`` (0.15 m) of a defender or a patroller after a step (a breach on the same
  step wins over it); the attacker then respawns outside;
- patrollers start on a ring outside the perimeter and intercept like defenders;
- scouts are fast and small and start far out; an attacker within a scout's sensing radius is
  *detected*, and a detected attacker is *reported*: that step every defence-side agent (defender,
  patroller, scout) observes it whatever the distance.

Each team's size, body radius, mass, ``max_speed``, ``u_range`` (VMAS holonomic force bound),
``sensing_radius``, ``spawn_radius`` range and reward weights are set per team in
``conf/task/gaingain/perimeter_defence.yaml``; a field left out takes its role's default
(:data:`ROLE_DEFAULTS`). Agents do not collide (contact is what the capture radius measures).

Neighbours and observation. Agent i observes agent j (intra- or inter-team) iff both are active,
their link is up, and |p_j - p_i| <= sensing radius of i's team, or j is a reported attacker and
i is on the defence side. Observation of every agent, one flat vector of size 4 + 5 (N - 1) for N
agents in all (the same for every architecture):

    [0:2]     own velocity (absolute)
    [2:4]     own position (absolute; the protected disc is centred at 0)
    then, for each OTHER agent in world order (teams in config order, agents by index; the agent
    itself skipped), 5 entries:
    [+0:+2]   its position minus own position
    [+2:+4]   its velocity (absolute)
    [+4]      flag: 1.0 iff observed (rule above)

Entries of an agent not observed are all zero, flag included, so its state cannot reach any
architecture's action. ``attention_gain`` reads this observation with
``token_layout=perimeter_defence`` (``models/tokens.py``; ``auto`` picks it), whose entity type is the other agent's
role (or "teammate"); ``radius_gnn`` finds the own position at ``position_slice`` [2, 4].

Rewards, the same for every member of a team (one team reward, as the shared MAPPO critic
assumes), per step: w_breach B + w_interception I + w_detection D - w_shaping S - w_control C.
For an attacker team B, I and D count its own members breaching, intercepted and detected; for a
defence team B counts all breaches, I the interceptions its members made (an attacker within the
capture radius of two defence agents credits both) and D the detections its members made (one per
scout and attacker in sensing range). Light shaping S: attackers, the mean distance of their
active members to the disc (0 inside); defence teams, the mean over active attackers of the
distance to the team's nearest active member. C is the mean of |u|^2 / u_range^2 over the
team's active members (u as clamped by VMAS).

``info`` of every agent, after the step: ``pos`` (after any respawn), ``active``, and the events
of the step: ``breaches`` (attackers: 1 if it breached), ``interceptions`` (attackers: 1 if
intercepted; defenders and patrollers: how many attackers it intercepted), ``detections``
(attackers: 1 if detected; scouts: how many attackers it detected). Summing an attacker group's
entries gives the game's breaches, interceptions and detections of the step.

Robustness options (``tasks/disruptions.py``, as in ``simple_tag_3v3``; both off by default):

- ``link_failure_probability`` p: at every step (and reset) each unordered pair of agents' link
  is down independently per env with probability p; a down link looks exactly like an agent out
  of range in both observations (entries 0, flag 0), and a scout whose link to an attacker is
  down does not detect it; a report reaches a defence-side agent only over an up link to a scout
  that detects the attacker.
- ``team_changes``: group -> list of [step, n_active], e.g. ``{"defender": [[0, 3], [50, 2]]}``;
  from that step (steps taken since reset) only the first n_active agents of the group are in
  play (all are before the first entry). Agents out of play are observed by nobody and observe
  nobody, do not move (actions zeroed, parked outside the arena), never count in breaches,
  interceptions or detections, and are left out of the shaping and control terms.
  ``teammate_flag_indices`` gives a graph model where an agent's flags for its teammates are.

Randomness (spawns, respawns and link failures) is drawn in fixed-size batches every step, so two
policies played on environments built with the same seed see the same random numbers: paired
comparisons (``evaluation.py``) share initial conditions and respawn draws episode by episode.

Rendering: team colours by role (shades for several teams of a role), the protected disc and the
capture circle of the defence agents.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Dict, List, Optional

import torch
from torch import Tensor
from torchrl.envs import EnvBase
from vmas.simulator.core import Agent, Sphere, World
from vmas.simulator.scenario import BaseScenario
from vmas.simulator.utils import Color

from benchmarl_gaingain.tasks.disruptions import Disruptions
from benchmarl_gaingain.tasks.registry import PackageTask, ScenarioObjectClass

ROLES = ("attacker", "defender", "patroller", "scout")
DEFENCE_ROLES = ("defender", "patroller", "scout")
INTERCEPTING_ROLES = ("defender", "patroller")
MIN_TEAMS, MAX_TEAMS = 2, 6
BLOCK = 5  # entries per other agent: relative position (2), velocity (2), flag (1)

# Colours by role; a second, third, ... team of a role is drawn lighter.
ROLE_COLOURS = {
    "attacker": Color.RED.value,
    "defender": Color.BLUE.value,
    "patroller": Color.GREEN.value,
    "scout": Color.ORANGE.value,
}


@dataclass(frozen=True)
class TeamSpec:
    """One team's dynamics, sensing and reward weights (module docstring)."""

    n_agents: int
    radius: float
    mass: float
    max_speed: float
    u_range: float
    sensing_radius: float
    spawn_radius: tuple  # (min, max) distance from the origin at spawn
    breach_reward: float
    interception_reward: float
    detection_reward: float
    shaping: float
    control_cost: float


# Terminal speed with VMAS's drag 0.25 and dt 0.1 is 0.4 u_range / mass; max_speed clamps it.
ROLE_DEFAULTS: Dict[str, TeamSpec] = {
    "attacker": TeamSpec(4, 0.05, 1.0, 0.8, 2.0, 1.0, (1.5, 2.0), 10.0, -5.0, -0.1, 0.1, 0.01),
    "defender": TeamSpec(3, 0.075, 1.5, 0.9, 3.0, 1.0, (0.6, 0.8), -10.0, 10.0, 0.0, 0.1, 0.02),
    "patroller": TeamSpec(2, 0.06, 1.0, 1.0, 2.5, 1.0, (1.0, 1.3), -5.0, 10.0, 0.0, 0.1, 0.01),
    "scout": TeamSpec(2, 0.04, 0.5, 1.5, 2.0, 1.5, (1.8, 2.4), -5.0, 0.0, 1.0, 0.1, 0.005),
}


def is_team_name(name: str) -> bool:
    """Whether a team (or BenchMARL group) name starts with a role: "attacker", "defender_b"."""
    return name.split("_")[0] in ROLES


def team_role(team: str) -> str:
    """The role of a team (or BenchMARL group): the first word of its name."""
    if not is_team_name(team):
        raise ValueError(
            f"perimeter_defence team {team!r}: a team name must be a role {ROLES} or "
            f"'<role>_<suffix>' (e.g. 'attacker_fast')"
        )
    return team.split("_")[0]


def team_specs(teams: Optional[Dict[str, dict]]) -> Dict[str, TeamSpec]:
    """Validated team specs, in config order, each field defaulting to its role's."""
    teams = {role: {} for role in ROLES} if teams is None else teams
    if not MIN_TEAMS <= len(teams) <= MAX_TEAMS:
        raise ValueError(
            f"perimeter_defence teams={sorted(teams)}: expected {MIN_TEAMS} to {MAX_TEAMS} teams"
        )
    roles = [team_role(team) for team in teams]
    if "attacker" not in roles or "defender" not in roles:
        raise ValueError(
            f"perimeter_defence teams={list(teams)} (roles {roles}): expected at least one attacker "
            "and one defender team"
        )
    known = {f.name for f in fields(TeamSpec)}
    specs = {}
    for team, options in teams.items():
        options = dict(options or {})
        unknown = sorted(set(options) - known)
        if unknown:
            raise ValueError(f"perimeter_defence team {team!r}: unknown options {unknown}; known: {sorted(known)}")
        if "spawn_radius" in options:
            options["spawn_radius"] = tuple(options["spawn_radius"])
        spec = TeamSpec(**{**ROLE_DEFAULTS[team_role(team)].__dict__, **options})
        low, high = spec.spawn_radius
        if not (isinstance(spec.n_agents, int) and spec.n_agents >= 1):
            raise ValueError(f"perimeter_defence team {team!r}: n_agents={spec.n_agents!r}, expected an int >= 1")
        if min(spec.radius, spec.mass, spec.max_speed, spec.u_range, spec.sensing_radius) <= 0:
            raise ValueError(
                f"perimeter_defence team {team!r}: radius, mass, max_speed, u_range and "
                f"sensing_radius must be > 0; got {spec}"
            )
        if not 0 <= low <= high:
            raise ValueError(
                f"perimeter_defence team {team!r}: spawn_radius={list(spec.spawn_radius)}, expected "
                "[min, max] with 0 <= min <= max"
            )
        specs[team] = spec
    return specs


def agent_names(teams: Dict[str, TeamSpec]) -> Dict[str, List[str]]:
    """The BenchMARL group map: team -> its agents' names, in world order."""
    return {team: [f"{team}_{i}" for i in range(spec.n_agents)] for team, spec in teams.items()}


def teammate_flag_indices(task_config: dict, group: str) -> List[int]:
    """Indices, in an agent's observation, of its flags for its teammates, teammates in group
    order with the agent itself skipped (the same list for every agent of the group)."""
    teams = team_specs(task_config.get("teams"))
    if group not in teams:
        raise ValueError(f"perimeter_defence has groups {list(teams)}, got {group!r}")
    first_block = sum(spec.n_agents for spec in list(teams.values())[: list(teams).index(group)])
    return [4 + BLOCK * (first_block + j) + BLOCK - 1 for j in range(teams[group].n_agents - 1)]


def pair_distances(pos: Tensor) -> Tensor:
    """[B, N, N] distances; vector norms, not cdist, so comparisons at a radius are exact."""
    return torch.linalg.vector_norm(pos.unsqueeze(-2) - pos.unsqueeze(-3), dim=-1)


class PerimeterDefenceScenario(BaseScenario):
    def make_world(
        self,
        batch_dim: int,
        device: torch.device,
        teams: Optional[Dict[str, dict]] = None,
        protected_radius: float = 0.5,
        arena_bound: float = 3.0,
        capture_radius: float = 0.15,
        link_failure_probability: float = 0.0,
        team_changes: Optional[dict] = None,
        **kwargs,
    ) -> World:
        if kwargs:
            raise ValueError(f"perimeter_defence: unknown options {sorted(kwargs)}")
        if min(protected_radius, arena_bound, capture_radius) <= 0:
            raise ValueError(
                f"perimeter_defence radii must be > 0; got protected_radius={protected_radius}, "
                f"arena_bound={arena_bound}, capture_radius={capture_radius}"
            )
        self.teams = team_specs(teams)
        for team, spec in self.teams.items():
            if team_role(team) == "attacker" and spec.spawn_radius[0] <= protected_radius:
                raise ValueError(
                    f"perimeter_defence team {team!r}: spawn_radius={list(spec.spawn_radius)} starts inside "
                    f"the protected disc (protected_radius={protected_radius}); attackers must spawn outside it"
                )
        self.protected_radius = protected_radius
        self.capture_radius = capture_radius
        # VMAS shows at least +-viewer_zoom^2 around the origin.
        self.viewer_zoom = math.sqrt(arena_bound)

        world = World(batch_dim, device, dt=0.1, substeps=1, x_semidim=arena_bound, y_semidim=arena_bound)
        role_count = {role: 0 for role in ROLES}
        team_of = []
        for t, (team, names) in enumerate(agent_names(self.teams).items()):
            spec, role = self.teams[team], team_role(team)
            shade = 0.35 * role_count[role] / (1 + role_count[role])  # later teams of a role lighter
            role_count[role] += 1
            colour = tuple(c + (1 - c) * shade for c in ROLE_COLOURS[role])
            for name in names:
                world.add_agent(
                    Agent(
                        name=name,
                        shape=Sphere(radius=spec.radius),
                        collide=False,
                        mass=spec.mass,
                        max_speed=spec.max_speed,
                        u_range=spec.u_range,
                        color=colour,
                    )
                )
                team_of.append(t)
        self.agent_index = {agent.name: i for i, agent in enumerate(world.agents)}
        self.agent_team = team_of

        def per_agent(values, dtype=torch.float32) -> Tensor:
            return torch.tensor(values, dtype=dtype, device=device)

        specs = list(self.teams.values())
        roles = [team_role(team) for team in self.teams]
        self.team_of = per_agent(team_of, torch.long)  # [N]
        self.team_members = torch.nn.functional.one_hot(self.team_of, len(specs)).T.bool()  # [T, N]
        agent_role = [roles[t] for t in team_of]
        self.is_attacker = per_agent([r == "attacker" for r in agent_role], torch.bool)
        self.is_defence = ~self.is_attacker
        self.intercepts = per_agent([r in INTERCEPTING_ROLES for r in agent_role], torch.bool)
        self.is_scout = per_agent([r == "scout" for r in agent_role], torch.bool)
        self.team_is_attacker = per_agent([r == "attacker" for r in roles], torch.bool)
        self.sensing = per_agent([specs[t].sensing_radius for t in team_of])
        self.u_range = per_agent([specs[t].u_range for t in team_of])
        self.spawn_low = per_agent([specs[t].spawn_radius[0] for t in team_of])
        self.spawn_high = per_agent([specs[t].spawn_radius[1] for t in team_of])
        weights = ("breach_reward", "interception_reward", "detection_reward", "shaping", "control_cost")
        self.weights = {w: per_agent([getattr(s, w) for s in specs]) for w in weights}  # [T] each

        n = len(world.agents)
        self.others = torch.arange(n, device=device).expand(n, -1)[~torch.eye(n, dtype=torch.bool, device=device)].view(n, n - 1)
        zeros = lambda *shape: torch.zeros(batch_dim, *shape, device=device)  # noqa: E731
        self.effort = zeros(n)  # |u|^2 / u_range^2 of the last action
        self.events = {key: zeros(n) for key in ("breaches", "interceptions", "detections")}
        self.team_reward = zeros(len(specs))
        self._view = None
        farthest = max(spec.sensing_radius for spec in specs)
        self.disruptions = Disruptions(
            world,
            [list(self.teams)[t] for t in team_of],
            link_failure_probability=link_failure_probability,
            team_changes=team_changes,
            # beyond the arena's diagonal plus any sensing radius, so nothing parked is observed
            parking_distance=2 * math.sqrt(2) * arena_bound + 2 * farthest,
        )
        return world

    # ------------------------------------------------------------------ game state
    def positions(self) -> Tensor:
        return torch.stack([agent.state.pos for agent in self.world.agents], dim=1)  # [B, N, 2]

    def velocities(self) -> Tensor:
        return torch.stack([agent.state.vel for agent in self.world.agents], dim=1)

    def _spawn(self, batch: int) -> Tensor:
        """[batch, N, 2] fresh spawn positions for every agent (used for the agents that need one)."""
        n = len(self.world.agents)
        angle = 2 * math.pi * torch.rand(batch, n, device=self.world.device)
        radius = self.spawn_low + (self.spawn_high - self.spawn_low) * torch.rand(batch, n, device=self.world.device)
        return radius.unsqueeze(-1) * torch.stack((angle.cos(), angle.sin()), dim=-1)

    def _place(self, pos: Tensor, vel: Optional[Tensor], env_index: Optional[int]) -> None:
        for i, agent in enumerate(self.world.agents):
            agent.set_pos(pos[..., i, :], batch_index=env_index)
            if vel is not None:
                agent.set_vel(vel[..., i, :], batch_index=env_index)

    def reset_world_at(self, env_index: Optional[int] = None):
        envs = slice(None) if env_index is None else env_index
        spawn = self._spawn(self.world.batch_dim)
        self._place(spawn[envs], None, env_index)  # VMAS zeroed the velocities
        self.disruptions.reset(env_index)
        self.effort[envs] = 0.0
        for value in self.events.values():
            value[envs] = 0.0
        self.team_reward[envs] = 0.0
        self._view = None

    def process_action(self, agent: Agent):
        self.disruptions.process_action(agent)

    def pre_step(self):
        u = torch.stack([agent.action.u for agent in self.world.agents], dim=1)
        self.effort = u.square().sum(-1) / self.u_range.square()

    def post_step(self):
        self.disruptions.post_step()  # the step count, links and who is in play for this step
        active = self.disruptions.active
        pos, vel = self.positions(), self.velocities()
        attacking = self.is_attacker & active  # [B, N]
        breached = attacking & (torch.linalg.vector_norm(pos, dim=-1) <= self.protected_radius)
        # within[b, a, k]: attacker a inside the capture circle of active interceptor k
        within = (pair_distances(pos) <= self.capture_radius) & (self.intercepts & active).unsqueeze(-2)
        within = within & (attacking & ~breached).unsqueeze(-1)
        intercepted = within.any(-1)
        credits = within.float().sum(-2)  # [B, N]: interceptions each interceptor made

        # Fresh spawns are drawn for everyone every step (same random numbers whatever happened).
        respawn = (breached | intercepted).unsqueeze(-1)
        spawn = self._spawn(pos.shape[0])
        pos = torch.where(respawn, spawn, pos)
        vel = torch.where(respawn, 0.0, vel)
        self._place(pos, vel, None)
        self._view = None
        view = self._step_view()

        detected = view["detected"]
        detections = torch.where(self.is_scout, view["detecting"].float().sum(-1), detected.float())
        self.events = {
            "breaches": breached.float(),
            "interceptions": torch.where(self.intercepts, credits, intercepted.float()),
            "detections": detections,
        }
        self.team_reward = self._team_rewards(pos, active, breached, intercepted, detected)

    def _team_rewards(self, pos, active, breached, intercepted, detected) -> Tensor:
        members = self.team_members  # [T, N]
        own = lambda flags: (flags.float().unsqueeze(-2) * members).sum(-1)  # noqa: E731  [B, T]
        all_breaches = breached.float().sum(-1, keepdim=True)
        breach = torch.where(self.team_is_attacker, own(breached), all_breaches)
        interception = torch.where(self.team_is_attacker, own(intercepted), own(self.events["interceptions"]))
        detection = torch.where(self.team_is_attacker, own(detected), own(self.events["detections"]))

        def member_mean(values: Tensor) -> Tensor:  # [B, N] -> [B, T] mean over active members
            weight = (active.unsqueeze(-2) & members).float()
            return (values.unsqueeze(-2) * weight).sum(-1) / weight.sum(-1).clamp(min=1)

        outside = (torch.linalg.vector_norm(pos, dim=-1) - self.protected_radius).clamp(min=0)
        # distance[b, t, a]: from attacker a to team t's nearest active member
        distance = torch.where(
            (active.unsqueeze(-2) & members).unsqueeze(-2), pair_distances(pos).unsqueeze(-3), math.inf
        ).amin(-1)
        attacking = (self.is_attacker & active).unsqueeze(-2)
        guarded = attacking & distance.isfinite()
        chase = torch.where(guarded, distance, 0.0).sum(-1) / guarded.sum(-1).clamp(min=1)
        shaping = torch.where(self.team_is_attacker, member_mean(outside), chase)
        w = self.weights
        return (
            w["breach_reward"] * breach
            + w["interception_reward"] * interception
            + w["detection_reward"] * detection
            - w["shaping"] * shaping
            - w["control_cost"] * member_mean(self.effort)
        )

    def _step_view(self) -> Dict[str, Tensor]:
        # Built once per step for every agent, then sliced: VMAS asks agent by agent.
        if self._view is None:
            pos, vel, active = self.positions(), self.velocities(), self.disruptions.active
            n = pos.shape[1]
            offsets = pos.unsqueeze(-3) - pos.unsqueeze(-2)  # [B, i, j, 2]: p_j - p_i
            distance = torch.linalg.vector_norm(offsets, dim=-1)
            linked = self.disruptions.link_up & (active.unsqueeze(-1) & active.unsqueeze(-2))
            linked = linked & ~torch.eye(n, dtype=torch.bool, device=pos.device)
            in_range = linked & (distance <= self.sensing.unsqueeze(-1))
            detecting = in_range & self.is_scout.unsqueeze(-1) & self.is_attacker  # [B, scout, attacker]
            detected = detecting.any(-2)
            # a report reaches agent i over an up link to a scout that detects the attacker
            reported = (linked.unsqueeze(-1) & detecting.unsqueeze(-3)).any(-2)  # [B, i, attacker]
            observed = in_range | (self.is_defence.unsqueeze(-1) & reported)
            block = torch.cat([offsets, vel.unsqueeze(-3).expand_as(offsets), torch.ones_like(distance).unsqueeze(-1)], -1)
            block = torch.where(observed.unsqueeze(-1), block, 0.0)
            rows = torch.arange(n, device=pos.device).unsqueeze(-1)
            seen = block[:, rows, self.others]  # [B, N, N - 1, 5], other agents in world order
            self._view = {
                "observation": torch.cat([vel, pos, seen.flatten(-2)], dim=-1),
                "observed": observed,
                "detecting": detecting,
                "detected": detected,
                "active": active.clone(),
            }
        return self._view

    def observation(self, agent: Agent) -> Tensor:
        return self._step_view()["observation"][:, self.agent_index[agent.name]]

    def reward(self, agent: Agent) -> Tensor:
        return self.team_reward[:, self.agent_team[self.agent_index[agent.name]]]

    def info(self, agent: Agent) -> Dict[str, Tensor]:
        i = self.agent_index[agent.name]
        return {
            "pos": agent.state.pos,
            "active": self._step_view()["active"][:, i].float(),
            **{key: value[:, i] for key, value in self.events.items()},
        }

    def extra_render(self, env_index: int = 0):
        from vmas.simulator import rendering

        perimeter = rendering.make_circle(radius=self.protected_radius, filled=False)
        perimeter.set_color(*Color.BLACK.value)
        disc = rendering.make_circle(radius=self.protected_radius, filled=True)
        disc.set_color(*Color.RED.value, alpha=0.08)
        geoms = [disc, perimeter]
        for i, agent in enumerate(self.world.agents):
            if self.intercepts[i]:
                ring = rendering.make_circle(radius=self.capture_radius, filled=False)
                transform = rendering.Transform()
                transform.set_translation(*agent.state.pos[env_index].tolist())
                ring.add_attr(transform)
                ring.set_color(*agent.color)
                geoms.append(ring)
        return geoms


class PerimeterDefenceClass(ScenarioObjectClass):
    """The yaml's ``max_steps`` stays VMAS's time-out; the rest are scenario options, and the
    groups are the teams (an explicit group map: ``<team>_<index>`` agents form group ``<team>``)."""

    def make_scenario(self) -> PerimeterDefenceScenario:
        return PerimeterDefenceScenario()

    def vmas_kwargs(self) -> dict:
        kwargs = super().vmas_kwargs()
        kwargs["group_map"] = agent_names(team_specs(kwargs.get("teams")))
        return kwargs

    def has_render(self, env: EnvBase) -> bool:
        return True


class PerimeterDefenceTask(PackageTask):
    """``gaingain/perimeter_defence``; config in ``conf/task/gaingain/perimeter_defence.yaml``."""

    PERIMETER_DEFENCE = None

    @staticmethod
    def associated_class():
        return PerimeterDefenceClass


TASK_NAME = f"{PerimeterDefenceTask.env_name()}/perimeter_defence"
TASKS = {TASK_NAME: PerimeterDefenceTask.PERIMETER_DEFENCE}


def roles_of(task_config: dict) -> Dict[str, str]:
    """Group -> role for a task config (teams in world order)."""
    return {team: team_role(team) for team in team_specs(task_config.get("teams"))}
