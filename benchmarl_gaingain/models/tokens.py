"""From BenchMARL inputs to neighbour tokens: the ``x_N^l`` of the paper.

A layout turns one agent's own inputs into a set of *local tokens*. Each token stands for one
entity the agent knows about (itself, a landmark, another agent) and carries

- ``state``: the entity's state x^p as the agent sees it, the vector that the gain block
  k^{l,p} multiplies in eq:final_action;
- ``features``: what the attention layers read (the state plus an entity-type code);
- ``distance``: how far the entity is from the agent (0 for the agent itself, ``inf`` for
  padding slots), from which the model builds the neighbour mask with ``comm_radius``.

Layouts never look at other agents' inputs; communication between teammates is the model's
business (see ``attention_gain.py``), so a layout cannot leak information by construction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Collection, Dict, Optional, Sequence, Tuple

import torch
from torch import Tensor

from benchmarl_gaingain.tasks.perimeter_defence import ROLES as PERIMETER_ROLES, is_team_name, team_role

LAYOUTS = ("auto", "simple_tag", "pursuit_evasion", "perimeter_defence", "flat", "structured")

# Input names read by the structured layout (our own scenarios emit them as a dict observation).
OWN_STATE, NEIGHBOUR_STATES, NEIGHBOUR_MASK = "own_state", "neighbour_states", "neighbour_mask"
OWN_FEATURES = "own_features"  # optional: read by the attention, multiplied by no gain


@dataclass
class Tokens:
    state: Tensor  # [*batch, n_agents, n_tokens, state_dim]
    features: Tensor  # [*batch, n_agents, n_tokens, feature_dim]
    distance: Tensor  # [*batch, n_agents, n_tokens]; token 0 is the agent itself (distance 0)


def _type_code(n_types: int, index: int, like: Tensor, n_tokens: int) -> Tensor:
    code = like.new_zeros(*like.shape[:-1], n_tokens, n_types)
    code[..., index] = 1.0
    return code


def _pad_last(x: Tensor, size: int) -> Tensor:
    return torch.nn.functional.pad(x, (0, size - x.shape[-1]))


class FlatLayout:
    """Generic layout for any task: the agent's whole input vector is its only token.

    Teammates become neighbours through communication (the model adds their tokens); their
    distance comes from ``position_slice`` (the [start, stop) indices of the agent's absolute
    position inside the input vector), which is needed only when ``comm_radius`` is finite.
    """

    name = "flat"
    communicates = True

    def __init__(self, input_sizes: Dict[str, int], position_slice: Optional[Sequence[int]]):
        self.input_names = list(input_sizes)
        self.state_dim = sum(input_sizes.values())
        self.feature_dim = self.state_dim
        self.position_slice = None if position_slice is None else slice(*position_slice)
        if position_slice is not None and position_slice[1] > self.state_dim:
            raise ValueError(
                f"AttentionGainConfig.position_slice={list(position_slice)} reaches past the "
                f"input vector of size {self.state_dim} (inputs {input_sizes})"
            )

    def local_tokens(self, inputs: Dict[str, Tensor]) -> Tokens:
        state = torch.cat([inputs[name] for name in self.input_names], dim=-1).unsqueeze(-2)
        return Tokens(state=state, features=state, distance=state.new_zeros(state.shape[:-1]))

    def positions(self, inputs: Dict[str, Tensor]) -> Tensor:
        """Absolute positions of the agents, [*batch, n_agents, dim]."""
        flat = torch.cat([inputs[name] for name in self.input_names], dim=-1)
        return flat[..., self.position_slice]


class EntityLayout:
    """Tokens gathered from a flat observation of entity blocks: the agent itself
    (state [pos, vel]), static entities ([rel pos, 0, 0]) and other agents ([rel pos, vel]).

    Subclasses describe where each entity's numbers sit in the observation; the tokens are
    then one gather. An optional visibility flag per agent marks entities the task hid.
    """

    communicates = False
    TYPES = ("self", "landmark", "teammate", "opponent")
    ENTITY_DIM = 4  # [position (2), velocity (2)]

    def __init__(self, obs_size: int, rows: Sequence[Sequence[int]], types: Sequence[int], flags: Sequence[int]):
        # rows[t]: observation indices of token t's [pos_x, pos_y, vel_x, vel_y]; index
        # obs_size reads a padded 0. flags[t]: index of its visibility flag, or obs_size + 1
        # (a padded 1: always visible).
        self.n_tokens = len(rows)
        self.state_dim = self.ENTITY_DIM
        self.feature_dim = self.ENTITY_DIM + len(self.TYPES)
        self.input_names = ["observation"]
        self.gather_index = torch.tensor(rows).flatten()
        self.flag_index = torch.tensor(flags)
        self.type_codes = torch.eye(len(self.TYPES))[list(types)]  # [n_tokens, n_types]
        self.is_self = torch.arange(self.n_tokens) == 0
        self._indices_on = {}  # (device, dtype) -> the four tensors above there

    def indices_on(self, device: torch.device, dtype: torch.dtype):
        """The layout's index tensors on ``device``, copied there once (not at every forward
        pass, which on a GPU would be a host-to-device copy per call)."""
        key = (device, dtype)
        if key not in self._indices_on:
            self._indices_on[key] = (
                self.gather_index.to(device),
                self.flag_index.to(device),
                self.type_codes.to(device, dtype),
                self.is_self.to(device),
            )
        return self._indices_on[key]

    def local_tokens(self, inputs: Dict[str, Tensor]) -> Tokens:
        obs = inputs["observation"]  # [*batch, n_agents, obs_size]
        gather, flags, type_codes, is_self = self.indices_on(obs.device, obs.dtype)
        padded = torch.nn.functional.pad(torch.nn.functional.pad(obs, (0, 1)), (0, 1), value=1.0)
        state = padded[..., gather].unflatten(-1, (self.n_tokens, self.ENTITY_DIM))
        visible = padded[..., flags] > 0.5
        return entity_tokens(state, visible, type_codes, is_self)


def entity_tokens(state: Tensor, visible: Tensor, type_codes: Tensor, is_self: Tensor) -> Tokens:
    """Entity tokens from their states [*batch, n_tokens, 4] ([rel pos, vel], the agent's own
    [pos, vel] where ``is_self`` [n_tokens]), visibility [*batch, n_tokens] and type codes
    [n_tokens, n_types]: an entity's distance is its relative position's norm (0 for the agent
    itself), inf when hidden."""
    types = type_codes.expand(*state.shape[:-1], -1)
    distance = torch.where(is_self, 0.0, torch.linalg.vector_norm(state[..., :2], dim=-1))
    distance = torch.where(visible, distance, math.inf)
    return Tokens(state=state, features=torch.cat([state, types], dim=-1), distance=distance)


def _check_groups(layout: str, group: str, group_sizes: Dict[str, int], expected: Tuple[str, str]) -> None:
    if set(group_sizes) != set(expected) or group not in group_sizes:
        raise ValueError(
            f"token_layout={layout!r} needs the groups {list(expected)}; got groups "
            f"{sorted(group_sizes)} and model group {group!r}"
        )


class SimpleTagLayout(EntityLayout):
    """VMAS ``simple_tag`` observations (``observe_same_team=True``, the default):
    [own vel (2), own pos (2), landmarks' relative positions (2 L), other agents' relative
    positions in world order (adversaries first), velocities of the other *good* agents]."""

    name = "simple_tag"

    def __init__(self, obs_size: int, group: str, group_sizes: Dict[str, int]):
        _check_groups(self.name, group, group_sizes, ("adversary", "agent"))
        is_adversary = group == "adversary"
        n_adv, n_good = group_sizes["adversary"], group_sizes["agent"]
        # Only good agents' velocities are observed.
        others_adversary = [True] * (n_adv - is_adversary) + [False] * (n_good - (not is_adversary))
        n_others, n_vel = len(others_adversary), others_adversary.count(False)
        landmark_dims = obs_size - 4 - 2 * n_others - 2 * n_vel
        if landmark_dims < 0 or landmark_dims % 2:
            raise ValueError(
                f"token_layout='simple_tag': group {group!r} observation has size {obs_size}, "
                f"expected 4 + 2*num_landmarks + {2 * n_others} (other agents' positions) + "
                f"{2 * n_vel} (good agents' velocities) for {n_adv} adversaries and "
                f"{n_good} good agents with observe_same_team=True"
            )
        n_landmarks = landmark_dims // 2
        zero, visible = obs_size, obs_size + 1
        rows = [[2, 3, 0, 1]] + [[4 + 2 * i, 5 + 2 * i, zero, zero] for i in range(n_landmarks)]
        pos0 = 4 + 2 * n_landmarks
        velocity_starts = iter(range(pos0 + 2 * n_others, obs_size, 2))
        for j, adversary in enumerate(others_adversary):
            if adversary:
                velocity = [zero, zero]
            else:
                start = next(velocity_starts)
                velocity = [start, start + 1]
            rows.append([pos0 + 2 * j, pos0 + 2 * j + 1, *velocity])
        types = [0] + [1] * n_landmarks + [2 if a == is_adversary else 3 for a in others_adversary]
        super().__init__(obs_size, rows, types, [visible] * len(rows))


class PursuitEvasionLayout(EntityLayout):
    """This package's ``simple_tag_3v3`` observations (groups ``pursuer`` and ``evader``):
    [own vel (2), own pos (2), obstacles' relative positions (2 L), then per other agent in
    world order (pursuers first): relative position (2), velocity (2), visibility flag (1)]."""

    name = "pursuit_evasion"

    def __init__(self, obs_size: int, group: str, group_sizes: Dict[str, int]):
        _check_groups(self.name, group, group_sizes, ("pursuer", "evader"))
        is_pursuer = group == "pursuer"
        others_pursuer = [True] * (group_sizes["pursuer"] - is_pursuer) + [False] * (
            group_sizes["evader"] - (not is_pursuer)
        )
        n_others = len(others_pursuer)
        obstacle_dims = obs_size - 4 - 5 * n_others
        if obstacle_dims < 0 or obstacle_dims % 2:
            raise ValueError(
                f"token_layout='pursuit_evasion': group {group!r} observation has size {obs_size}, "
                f"expected 4 + 2*num_obstacles + 5*{n_others} (other agents' position, velocity, flag)"
            )
        n_obstacles = obstacle_dims // 2
        zero, visible = obs_size, obs_size + 1
        rows = [[2, 3, 0, 1]] + [[4 + 2 * i, 5 + 2 * i, zero, zero] for i in range(n_obstacles)]
        flags = [visible] * len(rows)
        for j in range(n_others):
            block = 4 + 2 * n_obstacles + 5 * j
            rows.append(list(range(block, block + 4)))
            flags.append(block + 4)
        types = [0] + [1] * n_obstacles + [2 if p == is_pursuer else 3 for p in others_pursuer]
        super().__init__(obs_size, rows, types, flags)


class PerimeterDefenceLayout(EntityLayout):
    """This package's ``perimeter_defence`` observations (``tasks/perimeter_defence.py``), any
    2 to 6 teams: [own vel (2), own pos (2), then per other agent in world order (the groups in
    spec order, which is the task's team order): relative position (2), velocity (2), flag (1)].
    An agent's type is "teammate" (same group) or its team's role, read from the group name."""

    name = "perimeter_defence"
    TYPES = ("self", "teammate", *PERIMETER_ROLES)

    def __init__(self, obs_size: int, group: str, group_sizes: Dict[str, int]):
        if group not in group_sizes:
            raise ValueError(f"token_layout='perimeter_defence': model group {group!r} not in groups {list(group_sizes)}")
        types = [0]
        for other, size in group_sizes.items():
            code = 1 if other == group else self.TYPES.index(team_role(other))
            types += [code] * (size - (other == group))
        n_others = len(types) - 1
        if obs_size != 4 + 5 * n_others:
            raise ValueError(
                f"token_layout='perimeter_defence': group {group!r} observation has size {obs_size}, "
                f"expected 4 + 5*{n_others} (other agents' position, velocity, flag) for groups {group_sizes}"
            )
        always = obs_size + 1  # a padded 1: the agent itself is always visible
        rows = [[2, 3, 0, 1]] + [list(range(4 + 5 * j, 8 + 5 * j)) for j in range(n_others)]
        flags = [always] + [8 + 5 * j for j in range(n_others)]
        super().__init__(obs_size, rows, types, flags)


class StructuredLayout:
    """Layout of this package's own scenarios, which observe
    ``own_state`` [X], ``neighbour_states`` [P, X] and ``neighbour_mask`` [P] (True = neighbour).
    The scenario applies its own communication graph; padding slots have mask False.

    An optional ``own_features`` [F] (e.g. the normalised time step) joins the features of the
    agent's own token only (zeros on the others): the gains may depend on it through the
    attention, but it is no entity's state, so no gain block multiplies it."""

    name = "structured"
    communicates = False

    def __init__(self, input_shapes: Dict[str, Tuple[int, ...]]):
        missing = {OWN_STATE, NEIGHBOUR_STATES, NEIGHBOUR_MASK} - set(input_shapes)
        if missing:
            raise ValueError(
                f"token_layout='structured' needs observation keys {OWN_STATE!r}, "
                f"{NEIGHBOUR_STATES!r}, {NEIGHBOUR_MASK!r}; missing {sorted(missing)} "
                f"in inputs {input_shapes}"
            )
        own, neigh, mask = (input_shapes[k] for k in (OWN_STATE, NEIGHBOUR_STATES, NEIGHBOUR_MASK))
        if neigh[-1] != own[-1] or neigh[-2] != mask[-1]:
            raise ValueError(
                f"token_layout='structured': expected {NEIGHBOUR_STATES} of shape [P, X] with "
                f"X = {OWN_STATE} size and {NEIGHBOUR_MASK} of shape [P]; got {OWN_STATE} "
                f"{own}, {NEIGHBOUR_STATES} {neigh}, {NEIGHBOUR_MASK} {mask}"
            )
        self.state_dim = own[-1]
        self.own_feature_dim = input_shapes[OWN_FEATURES][-1] if OWN_FEATURES in input_shapes else 0
        self.feature_dim = self.state_dim + 2 + self.own_feature_dim  # + [is self, is neighbour]
        self.input_names = [OWN_STATE, NEIGHBOUR_STATES, NEIGHBOUR_MASK] + ([OWN_FEATURES] if self.own_feature_dim else [])

    def local_tokens(self, inputs: Dict[str, Tensor]) -> Tokens:
        own = inputs[OWN_STATE]  # [*batch, n_agents, X]
        neighbours = inputs[NEIGHBOUR_STATES]
        is_neighbour = inputs[NEIGHBOUR_MASK].bool()
        state = torch.cat([own.unsqueeze(-2), neighbours], dim=-2)
        n_neighbours = neighbours.shape[-2]
        types = torch.cat(
            [_type_code(2, 0, own, 1), _type_code(2, 1, own, n_neighbours)], dim=-2
        )
        distance = torch.cat(
            [
                own.new_zeros(*own.shape[:-1], 1),
                torch.where(is_neighbour, 0.0, math.inf).to(own.dtype),
            ],
            dim=-1,
        )
        features = torch.cat([state, types], dim=-1)
        if self.own_feature_dim:
            own_features = torch.cat(
                [inputs[OWN_FEATURES].unsqueeze(-2), own.new_zeros(*own.shape[:-1], n_neighbours, self.own_feature_dim)],
                dim=-2,
            )
            features = torch.cat([features, own_features], dim=-1)
        return Tokens(state=state, features=features, distance=distance)


def append_extra_tokens(tokens: Tokens, extras: Sequence[Tensor]) -> Tokens:
    """Inputs a layout does not read (e.g. the action fed to a Q critic) become one token each,
    zero-padded to a common size and flagged by one more feature."""
    if not extras:
        return tokens
    state_dim = max([tokens.state.shape[-1]] + [e.shape[-1] for e in extras])
    feature_dim = max([tokens.features.shape[-1]] + [e.shape[-1] for e in extras])
    extra = torch.stack([_pad_last(e, max(state_dim, feature_dim)) for e in extras], dim=-2)

    def flagged(x: Tensor, value: float) -> Tensor:
        return torch.nn.functional.pad(_pad_last(x, feature_dim), (0, 1), value=value)

    return Tokens(
        state=torch.cat([_pad_last(tokens.state, state_dim), extra[..., :state_dim]], dim=-2),
        features=torch.cat([flagged(tokens.features, 0.0), flagged(extra[..., :feature_dim], 1.0)], -2),
        distance=torch.cat([tokens.distance, tokens.distance.new_zeros(extra.shape[:-1])], -1),
    )


# Entity layouts by name, with a test of the BenchMARL groups that each one reads.
ENTITY_LAYOUTS: Dict[str, Tuple[type, Callable[[Collection[str]], bool]]] = {
    SimpleTagLayout.name: (SimpleTagLayout, lambda groups: set(groups) == {"adversary", "agent"}),
    PursuitEvasionLayout.name: (PursuitEvasionLayout, lambda groups: set(groups) == {"pursuer", "evader"}),
    # any 2 to 6 teams named by their roles ("attacker", "defender_b", ...)
    PerimeterDefenceLayout.name: (PerimeterDefenceLayout, lambda groups: all(map(is_team_name, groups))),
}
