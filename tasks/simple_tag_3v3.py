"""The 3 v 3 pursuit-evasion game of the paper's Section ``subsec:marl_results`` as a VMAS scenario,
and its BenchMARL task ``task=gaingain/simple_tag_3v3``.

The game is VMAS's ``simple_tag`` (subclassed, not copied: physics, spawning, agent bodies and
rewards are VMAS's) with these changes:

- 3 pursuers (VMAS adversaries) named ``pursuer_0..2`` and 3 evaders (VMAS good agents) named
  ``evader_0..2``, so BenchMARL forms the groups ``pursuer`` and ``evader``. World order, the
  order of "other agents" below, is pursuers first, then evaders.
- 2 circular obstacles (VMAS landmarks) of radius ``obstacle_radius`` = 0.2 m, centres drawn
  uniformly in [-(bound - 0.1), bound - 0.1]^2 by simple_tag's reset; the arena is
  [-bound, bound]^2 = 2 x 2 m (VMAS clamps positions to it). Episodes last ``max_steps`` = 100
  steps (a VMAS time-out).
- Catch radius. simple_tag counts a catch with ``is_collision``: distance < pursuer radius +
  evader radius = 0.075 + 0.05 = 0.125 m, strictly, from the body sizes. Here ``is_collision``
  is overridden to distance <= ``catch_radius`` (0.125 m), the paper's Iverson bracket
  [min_j ||q^l - q^p|| <= 0.125]; the bodies (hence physical contact) are unchanged. Everything
  that reads catches goes through it, so VMAS's catch rewards keep their meaning: +10 to a
  pursuer per evader it catches (summed over the pursuer team with
  ``adversaries_share_rew``), -10 to an evader per pursuer catching it, and
  ``respawn_at_catch`` respawns at this radius too. The distance shaping of the paper (evaders
  + 0.1 x the sum of distances to pursuers, pursuers - 0.1 x the distance to the nearest
  evader) is simple_tag's ``shape_agent_rew`` / ``shape_adversary_rew``, on in the yaml.

Observation of every agent (pursuer or evader), one flat vector of size
4 + 2 O + 5 (P + E - 1) = 33 for O = 2 obstacles, P = E = 3:

    index        entry
    [0:2]        own velocity (absolute)
    [2:4]        own position (absolute, the arena centre is 0)
    [4:4+2O]     each obstacle's centre minus own position, obstacle by obstacle
    then, for each OTHER agent in world order (pursuers first, then evaders; the agent itself
    skipped), 5 entries:
    [+0:+2]      its position minus own position
    [+2:+4]      its velocity (absolute) if it is an evader, 0 0 if it is a pursuer
    [+4]         visibility flag: 1.0 iff ||relative position|| <= observation_radius (1 m)

Entries of an agent farther than ``observation_radius`` are all zero, flag included, so every
architecture gets the same local information. Obstacles are always observed.

``full_observation_teams`` (default none) lists teams whose agents see every agent, however
far: the same 33 entries, with the radius lifted (flags 1 for everyone in play). This is the
paper's centralized MLP baseline ("it collects the observations of all agents of all teams"):
every agent's position, and every evader's velocity, relative to the observer; pursuers'
velocities stay unobserved as in the local game. It changes only what a team observes, so
policies trained with and without it play one game (``evaluation.rollout`` gives each group
the observation it was trained on), and a policy trained with it is the architecture
``<model>_global`` (``policy_io.architecture_name``). For pursuer_0 the
other-agent blocks are pursuer_1, pursuer_2, evader_0, evader_1, evader_2 (starting at indices 8,
13, 18, 23, 28); for evader_0 they are pursuer_0, pursuer_1, pursuer_2, evader_1, evader_2.

``info`` of every agent: ``pos``, its absolute position, so an evaluation can count catches
(distances between BenchMARL's ``(pursuer, "info", "pos")`` and ``(evader, "info", "pos")``)
from a rollout without re-simulating.

Robustness options (``tasks/disruptions.py``; both off by default, leaving the game above as it
is): ``link_failure_probability`` p drops the link of each pursuer/evader pair independently
per environment at every step, and a dropped link looks exactly like an agent out of range in
both agents' observations (block zero, flag 0); ``team_changes``, e.g.
``{"pursuer": [[0, 2], [50, 3]]}``, keeps only the first ``n_active`` agents of a team in play
from each listed step on: the others are hidden from everyone (as out of range), see no one,
do not move (parked outside the arena, actions zeroed) and never catch or get caught.
``teammate_flag_indices`` gives, for a graph model, where an agent's flags for its teammates are.
"""

from __future__ import annotations

import math
from typing import Dict, List, Mapping, Optional, Sequence

import torch
from torch import Tensor
from vmas.scenarios.mpe.simple_tag import Scenario as SimpleTagScenario
from vmas.simulator.core import Agent, Landmark, Sphere
from vmas.simulator.utils import Color

from benchmarl_gaingain.tasks.disruptions import Disruptions
from benchmarl_gaingain.tasks.registry import PackageTask, ScenarioObjectClass


# simple_tag options that would change the observation; this scenario's layout is fixed.
_OBSERVATION_OPTIONS = ("observe_same_team", "observe_pos", "observe_vel")
TEAMS = ("pursuer", "evader")  # world order


def teammate_flag_indices(group: str, num_pursuers: int = 3, num_evaders: int = 3, num_obstacles: int = 2) -> List[int]:
    """Indices, in an agent's observation, of its visibility flags for its teammates, teammates in
    group order with the agent itself skipped (the same list for every agent of the group)."""
    if group not in TEAMS:
        raise ValueError(f"simple_tag_3v3 has groups {TEAMS}, got {group!r}")
    size, first_block = (num_pursuers, 0) if group == "pursuer" else (num_evaders, num_pursuers)
    blocks_start = 4 + 2 * num_obstacles
    return [blocks_start + 5 * (first_block + j) + 4 for j in range(size - 1)]


class SimpleTag3v3Scenario(SimpleTagScenario):
    def make_world(
        self,
        batch_dim: int,
        device: torch.device,
        num_pursuers: int = 3,
        num_evaders: int = 3,
        num_obstacles: int = 2,
        obstacle_radius: float = 0.2,
        observation_radius: float = 1.0,
        catch_radius: float = 0.125,
        link_failure_probability: float = 0.0,
        team_changes: Optional[Mapping[str, Sequence[Sequence[int]]]] = None,
        full_observation_teams: Sequence[str] = (),
        **kwargs,
    ):
        fixed = sorted(set(kwargs) & set(_OBSERVATION_OPTIONS))
        if fixed:
            raise ValueError(
                f"simple_tag_3v3 has a fixed observation (see its module docstring); "
                f"options {fixed} are not supported"
            )
        if min(catch_radius, observation_radius, obstacle_radius) <= 0:
            raise ValueError(
                f"simple_tag_3v3 radii must be > 0; got catch_radius={catch_radius}, "
                f"observation_radius={observation_radius}, obstacle_radius={obstacle_radius}"
            )
        unknown = sorted(set(full_observation_teams) - set(TEAMS))
        if unknown:
            raise ValueError(f"simple_tag_3v3 full_observation_teams: unknown teams {unknown}; the teams are {TEAMS}")
        self.observation_radius = observation_radius
        self.catch_radius = catch_radius
        self.full_observation_teams = frozenset(full_observation_teams)
        # simple_tag's own landmarks have a fixed radius; the obstacles are added below instead.
        world = super().make_world(
            batch_dim,
            device,
            num_adversaries=num_pursuers,
            num_good_agents=num_evaders,
            num_landmarks=0,
            **kwargs,
        )
        # VMAS has no public setter for names; they are only read after make_world, when the
        # environment builds its per-agent dicts and torchrl its groups ("<group>_<index>").
        for team, adversary in (("pursuer", True), ("evader", False)):
            members = [agent for agent in world.agents if agent.adversary == adversary]
            for index, agent in enumerate(members):
                agent._name = f"{team}_{index}"
        for index in range(num_obstacles):
            world.add_landmark(
                Landmark(
                    name=f"obstacle_{index}",
                    collide=True,
                    shape=Sphere(radius=obstacle_radius),
                    color=Color.BLACK,
                )
            )
        self.disruptions = Disruptions(
            world,
            ["pursuer" if agent.adversary else "evader" for agent in world.agents],
            link_failure_probability=link_failure_probability,
            team_changes=team_changes,
            # beyond the arena's diagonal plus the observation radius, so nothing parked is observed
            parking_distance=2 * math.sqrt(2) * self.bound + 2 * observation_radius,
        )
        return world

    def reset_world_at(self, env_index: Optional[int] = None):
        super().reset_world_at(env_index)
        self.disruptions.reset(env_index)

    def process_action(self, agent: Agent):
        self.disruptions.process_action(agent)

    def post_step(self):
        self.disruptions.post_step()

    def is_collision(self, agent1: Agent, agent2: Agent) -> Tensor:
        """A catch: distance <= catch_radius (simple_tag: < the sum of the body radii)."""
        distance = torch.linalg.vector_norm(agent1.state.pos - agent2.state.pos, dim=-1)
        in_play = self.disruptions.is_active(agent1) & self.disruptions.is_active(agent2)
        return (distance <= self.catch_radius) & in_play

    def observation(self, agent: Agent) -> Tensor:
        others = [other for other in self.world.agents if other is not agent]
        relative = torch.stack([other.state.pos for other in others], dim=-2) - agent.state.pos.unsqueeze(-2)
        # Only evaders' velocities are observed (paper: "velocities of their neighbouring evaders").
        velocity = torch.stack(
            [torch.zeros_like(other.state.vel) if other.adversary else other.state.vel for other in others],
            dim=-2,
        )
        in_range = torch.linalg.vector_norm(relative, dim=-1) <= self.observation_radius
        if TEAMS[0 if agent.adversary else 1] in self.full_observation_teams:
            in_range = torch.ones_like(in_range)
        visible = (in_range & self.disruptions.sees(agent, others)).unsqueeze(-1)
        block = torch.cat([relative, velocity, torch.ones_like(relative[..., :1])], dim=-1)
        seen = torch.where(visible, block, 0.0)
        obstacles = [obstacle.state.pos - agent.state.pos for obstacle in self.world.landmarks]
        return torch.cat([agent.state.vel, agent.state.pos, *obstacles, seen.flatten(-2)], dim=-1)

    def info(self, agent: Agent) -> Dict[str, Tensor]:
        return {"pos": agent.state.pos}


class SimpleTag3v3Class(ScenarioObjectClass):
    """The yaml's ``max_steps`` stays VMAS's time-out, the rest are scenario options."""

    def make_scenario(self) -> SimpleTag3v3Scenario:
        return SimpleTag3v3Scenario()


class SimpleTag3v3Task(PackageTask):
    """``gaingain/simple_tag_3v3``; config in ``conf/task/gaingain/simple_tag_3v3.yaml``."""

    SIMPLE_TAG_3V3 = None

    @staticmethod
    def associated_class():
        return SimpleTag3v3Class
