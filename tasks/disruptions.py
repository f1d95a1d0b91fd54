"""Communication-link failures and mid-episode team-size changes for a VMAS world.

The scenarios of this package that take the robustness options (``link_failure_probability``,
``team_changes``) keep one :class:`Disruptions` per world and ask it, for every observation,
which other agents an agent may see, and, for every catch, whether both agents are in play.

- Link failures. At every step (and at reset), the link between each unordered pair of agents
  is down, independently per environment, with probability ``link_failure_probability``. A
  scenario treats a down link exactly like an agent out of range. The draws use torch's global
  generator, which VMAS seeds and keeps apart from the caller's (``local_seed``), and their
  number does not depend on the state, so two rollouts from the same seed see the same
  failures whatever the policies do (common random numbers across architectures).
- Team changes. ``team_changes`` maps a team to ``[[step, n_active], ...]``: from that step on
  (``step`` = environment steps taken in the episode, 0 = the first observation) only the first
  ``n_active`` agents of the team, in world order, are in play; before its first entry the
  whole team is. An agent out of play is hidden from everyone and sees no one, its actions are
  zeroed, and it is parked outside the arena at its own spot (``parking_distance`` x (k + 1)
  along x for world index k, so parked agents are also far from each other). VMAS clamps
  positions into the arena at every physics substep, which would pull a parked agent back into
  play, so the world's state integration puts parked agents back after every substep. An agent
  that comes (back) into play starts at rest where it spawned at the episode's reset.

Nothing here draws random numbers or moves an agent when both options are off, so a scenario's
default behaviour is unchanged. Scenarios' reward shaping sees parked agents at their parking
spot (it is not meant for training with team changes); catches never involve them.
"""

from __future__ import annotations

import numbers
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import torch
from torch import Tensor
from vmas.simulator.core import Agent, World


def check_link_failure_probability(value) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not 0 <= value <= 1:
        raise ValueError(f"link_failure_probability must be a number in [0, 1], got {value!r}")
    return float(value)


def parse_team_changes(
    team_changes: Optional[Mapping[str, Sequence[Sequence[int]]]], team_sizes: Mapping[str, int]
) -> Dict[str, List[Tuple[int, int]]]:
    """Validates ``{team: [[step, n_active], ...]}`` against the team sizes; returns the
    entries as (step, n_active) tuples, teams without changes left out."""
    if team_changes is None:
        return {}
    if not isinstance(team_changes, Mapping):
        raise ValueError(
            f"team_changes must map a team ({sorted(team_sizes)}) to [[step, n_active], ...], "
            f"got {team_changes!r}"
        )
    schedule = {}
    for team, entries in team_changes.items():
        if team not in team_sizes:
            raise ValueError(f"team_changes names team {team!r}; the teams are {sorted(team_sizes)}")
        parsed = []
        for entry in entries:
            if (
                isinstance(entry, (str, bytes))
                or not isinstance(entry, Sequence)
                or len(entry) != 2
                or not all(isinstance(v, numbers.Integral) and not isinstance(v, bool) for v in entry)
            ):
                raise ValueError(
                    f"team_changes[{team!r}] entry {entry!r}: expected a pair of ints [step, n_active]"
                )
            step, n_active = int(entry[0]), int(entry[1])
            if step < 0:
                raise ValueError(f"team_changes[{team!r}] entry {list(entry)}: step must be >= 0")
            if not 0 <= n_active <= team_sizes[team]:
                raise ValueError(
                    f"team_changes[{team!r}] entry {list(entry)}: n_active must be in "
                    f"[0, {team_sizes[team]}] (the team's size)"
                )
            if parsed and step <= parsed[-1][0]:
                raise ValueError(
                    f"team_changes[{team!r}]: steps must increase, got {step} after {parsed[-1][0]}"
                )
            parsed.append((step, n_active))
        if parsed:
            schedule[team] = parsed
    return schedule


class Disruptions:
    """Link and team state of one batched world (see the module docstring).

    Args:
        world: the VMAS world, its agents already added.
        teams: the team of each agent of ``world.agents``, in world order.
        link_failure_probability: per step, per unordered pair, per environment.
        team_changes: ``{team: [[step, n_active], ...]}``.
        parking_distance: metres; more than any observation or catch distance from the arena.
    """

    def __init__(
        self,
        world: World,
        teams: Sequence[str],
        link_failure_probability: float = 0.0,
        team_changes: Optional[Mapping[str, Sequence[Sequence[int]]]] = None,
        parking_distance: float = 10.0,
    ):
        if len(teams) != len(world.agents):
            raise ValueError(f"{len(teams)} teams given for {len(world.agents)} agents")
        self.world = world
        self.link_failure_probability = check_link_failure_probability(link_failure_probability)
        sizes = {team: list(teams).count(team) for team in dict.fromkeys(teams)}
        self.schedule = parse_team_changes(team_changes, sizes)
        batch, n, device = world.batch_dim, len(world.agents), world.device
        self.index = {agent.name: k for k, agent in enumerate(world.agents)}
        # Rank of each agent inside its team: the first n_active ranks are in play.
        self.rank = [list(teams)[:k].count(team) for k, team in enumerate(teams)]
        self.teams = list(teams)
        self.step = torch.zeros(batch, dtype=torch.long, device=device)
        self.link_up = torch.ones(batch, n, n, dtype=torch.bool, device=device)
        self.active = torch.ones(batch, n, dtype=torch.bool, device=device)
        self.spawn = torch.zeros(batch, n, world.dim_p, device=device)
        self.parking = torch.zeros(n, world.dim_p, device=device)
        self.parking[:, 0] = parking_distance * torch.arange(1, n + 1, device=device)
        if self.schedule:
            integrate = world._integrate_state

            def integrate_then_keep_parked(entity, substep):
                integrate(entity, substep)
                if entity.name in self.index:
                    self._hold_parked(entity)

            world._integrate_state = integrate_then_keep_parked

    # ------------------------------------------------------------------ queries
    def is_active(self, agent: Agent) -> Tensor:
        """[batch] bool: the agent is in play."""
        return self.active[:, self.index[agent.name]]

    def sees(self, agent: Agent, others: Sequence[Agent]) -> Tensor:
        """[batch, len(others)] bool: the link to each other agent is up and both are in play
        (the scenario adds its own range condition)."""
        k = self.index[agent.name]
        columns = [self.index[other.name] for other in others]
        return self.link_up[:, k, columns] & self.active[:, columns] & self.active[:, k : k + 1]

    # ------------------------------------------------------------------ scenario hooks
    def reset(self, env_index: Optional[int]) -> None:
        """After the scenario's reset of ``env_index`` (None: every environment)."""
        envs = slice(None) if env_index is None else slice(env_index, env_index + 1)
        self.step[envs] = 0
        self.spawn[envs] = torch.stack([agent.state.pos[envs] for agent in self.world.agents], dim=1)
        self._draw_links(envs)
        self._apply_schedule()

    def post_step(self) -> None:
        self.step += 1
        self._draw_links(slice(None))
        self._apply_schedule()

    def process_action(self, agent: Agent) -> None:
        if self.schedule:
            agent.action.u = torch.where(self.is_active(agent).unsqueeze(-1), agent.action.u, 0.0)

    # ------------------------------------------------------------------ internals
    def _draw_links(self, envs: slice) -> None:
        if self.link_failure_probability == 0:
            return
        shape = self.link_up[envs].shape
        up = torch.rand(shape, device=self.world.device) >= self.link_failure_probability
        up = up.triu(diagonal=1)  # one draw per unordered pair
        self.link_up[envs] = up | up.transpose(-1, -2) | torch.eye(shape[-1], dtype=torch.bool, device=up.device)

    def _apply_schedule(self) -> None:
        if not self.schedule:
            return
        before = self.active.clone()
        n_active = {team: self._n_active(team) for team in self.schedule}
        for k, (team, rank) in enumerate(zip(self.teams, self.rank)):
            if team in n_active:
                self.active[:, k] = rank < n_active[team]
        arriving = self.active & ~before
        for k, agent in enumerate(self.world.agents):
            pos = torch.where(arriving[:, k : k + 1], self.spawn[:, k], agent.state.pos)
            agent.set_pos(pos, batch_index=None)
            agent.set_vel(torch.where(arriving[:, k : k + 1], 0.0, agent.state.vel), batch_index=None)
            self._hold_parked(agent)

    def _n_active(self, team: str) -> Tensor:
        """[batch] the team's number of agents in play at each environment's current step."""
        steps, counts = (torch.tensor(column, device=self.step.device) for column in zip(*self.schedule[team]))
        entry = torch.searchsorted(steps, self.step, right=True) - 1
        full = self.teams.count(team)
        return torch.where(entry >= 0, counts[entry.clamp(min=0)], full)

    def _hold_parked(self, agent: Agent) -> None:
        k = self.index[agent.name]
        parked = ~self.active[:, k : k + 1]
        agent.state.pos = torch.where(parked, self.parking[k], agent.state.pos)
        agent.state.vel = torch.where(parked, 0.0, agent.state.vel)
