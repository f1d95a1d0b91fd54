"""Batched games between exported team policies, and the paper's paired test, for any team.

A game is a task whose teams (BenchMARL groups) each play one exported policy. All episodes of
a game run as one vectorized VMAS rollout with deterministic actions. A paired comparison names
one *role* of the game: candidate and challenged policies play that role, every other role is
played by the same fixed policies, on environments built with the same seed, so episode e
starts from the same initial condition for both (and, in the perimeter game, sees the same
respawn draws: the scenario draws its random numbers independently of the policies).

Per game (:data:`GAMES`) a role maps to its group and has a per-episode metric with a direction:

- ``vmas/simple_tag`` and ``gaingain/simple_tag_3v3``: roles ``pursuer`` and ``evader``, metric
  cumulative catches (``stats.cumulative_catches``); a pursuer wins an episode with more, an
  evader with fewer.
- ``gaingain/perimeter_defence``: every team is a role of its own name; metric breaches per
  episode (all attacker teams together); an attacker team wins an episode with more breaches,
  a defence-side team (defenders, patrollers, scouts) with fewer, i.e. with more breaches
  prevented.

``episode_metrics`` gives the perimeter game's per-episode breaches, interceptions, detections
and team returns for evaluations that report them (``experiments/perimeter.py``).
``load_policy_folder`` loads a folder of ``<architecture>/<group>.pt`` files, checking each
file against its place. ``exploration_scales`` reads a stochastic policy's exploration scale
over a game.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, Mapping, Optional, Sequence, Tuple

import torch
from benchmarl.algorithms import algorithm_config_registry
from benchmarl.environments import task_config_registry
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.envs.utils import ExplorationType, set_exploration_type

from benchmarl_gaingain.policy_io import FULL_OBSERVATION_OPTION, load_group_policy, LoadedPolicy, RESTARTABLE_PLAYERS
from benchmarl_gaingain.stats import cumulative_catches, paired_test, PairedTestResult, ROLES
from benchmarl_gaingain.tasks.perimeter_defence import roles_of, TASK_NAME as PERIMETER_TASK

# BenchMARL group playing each role of the pursuit-evasion tasks.
ROLE_GROUPS: Dict[str, Dict[str, str]] = {
    "vmas/simple_tag": {"pursuer": "adversary", "evader": "agent"},
    "gaingain/simple_tag_3v3": {"pursuer": "pursuer", "evader": "evader"},
}
OWN_VELOCITY, OWN_POSITION = slice(0, 2), slice(2, 4)  # [own vel, own pos, ...] in both tasks' observations
DEFAULT_CATCH_RADIUS = 0.125
# stats.paired_outcomes names the two directions by role: a pursuer wins with more, an evader with fewer.
_DIRECTION = {True: "pursuer", False: "evader"}


@dataclass(frozen=True)
class Game:
    """What a paired comparison needs to know about a task.

    roles: task config -> {role: group}, in the task's group order.
    metric_name: what ``metric`` counts, per episode.
    metric: (the rollout's "next" tensordict [episodes, steps], task config) -> [episodes].
    higher_wins: (role, task config) -> whether more of the metric wins an episode for it.
    """

    roles: Callable[[Mapping], Dict[str, str]]
    metric_name: str
    metric: Callable[[TensorDictBase, Mapping], torch.Tensor]
    higher_wins: Callable[[str, Mapping], bool]


def _catches(task_name: str) -> Callable[[TensorDictBase, Mapping], torch.Tensor]:
    groups = ROLE_GROUPS[task_name]

    def catches(after_step: TensorDictBase, task_config: Mapping) -> torch.Tensor:
        return cumulative_catches(
            after_step[groups["pursuer"], "observation"][..., OWN_POSITION],
            after_step[groups["evader"], "observation"][..., OWN_POSITION],
            catch_radius=task_config.get("catch_radius", DEFAULT_CATCH_RADIUS),
        )

    return catches


def attacker_groups(task_config: Mapping) -> list:
    return [group for group, role in roles_of(task_config).items() if role == "attacker"]


def perimeter_events(after_step: TensorDictBase, task_config: Mapping, event: str) -> torch.Tensor:
    """Per-episode count of ``event`` (breaches, interceptions, detections): the attackers'
    per-step flags (``tasks/perimeter_defence.py``, info) summed over steps and attackers."""
    return sum(
        after_step[group, "info", event].sum(dim=(-3, -2, -1)) for group in attacker_groups(task_config)
    ).round().long()


def perimeter_breaches(after_step: TensorDictBase, task_config: Mapping) -> torch.Tensor:
    return perimeter_events(after_step, task_config, "breaches")


GAMES: Dict[str, Game] = {
    **{
        task_name: Game(
            roles=lambda config, groups=groups: dict(groups),
            metric_name="catches",
            metric=_catches(task_name),
            higher_wins=lambda role, config: role == "pursuer",
        )
        for task_name, groups in ROLE_GROUPS.items()
    },
    PERIMETER_TASK: Game(
        roles=lambda config: {team: team for team in roles_of(config)},
        metric_name="breaches",
        metric=perimeter_breaches,
        higher_wins=lambda role, config: roles_of(config)[role] == "attacker",
    ),
}


def game_of(task_name: str) -> Game:
    if task_name not in GAMES:
        raise ValueError(f"no paired-comparison game known for task {task_name!r}; known: {sorted(GAMES)}")
    return GAMES[task_name]


def role_groups(task_name: str) -> Dict[str, str]:
    """Pursuer and evader groups of a pursuit-evasion task."""
    if task_name not in ROLE_GROUPS:
        raise ValueError(f"no pursuer/evader roles known for task {task_name!r}; known: {sorted(ROLE_GROUPS)}")
    return ROLE_GROUPS[task_name]


def game_roles(policy: LoadedPolicy) -> Dict[str, str]:
    """{role: group} of the game a policy was trained on."""
    return game_of(policy.task_name).roles(policy.task_config)


def _check_role(policy: LoadedPolicy, role: str) -> None:
    roles = game_roles(policy)
    if role not in roles:
        raise ValueError(f"task {policy.task_name!r} has no role {role!r}; roles: {list(roles)}")
    if policy.group != roles[role]:
        raise ValueError(
            f"{policy.source} is the policy of group {policy.group!r}; the {role} of task "
            f"{policy.task_name!r} is group {roles[role]!r}"
        )


def rollout(players: Sequence[LoadedPolicy], episodes: int, seed: int) -> TensorDictBase:
    """One batched game of ``episodes`` episodes, one policy per group of the task (the task
    config of the first); the rollout's "next" tensordict, [episodes, steps]."""
    return rollout_steps(players, episodes, seed)["next"]  # the states after each step, which the metrics count on


def players_task_config(players: Sequence[LoadedPolicy]) -> Dict:
    """The task config of a game between ``players`` (the first's), observed by each group as
    its player was trained: the full-observation teams are the groups whose player had them."""
    config = dict(players[0].task_config)
    full = [p.group for p in players if p.group in (p.task_config.get(FULL_OBSERVATION_OPTION) or ())]
    if full or FULL_OBSERVATION_OPTION in config:
        config[FULL_OBSERVATION_OPTION] = full
    return config


def rollout_steps(players: Sequence[LoadedPolicy], episodes: int, seed: int) -> TensorDictBase:
    """``rollout``'s whole tensordict, [episodes, steps]: each step's observations and actions,
    and under "next" the states after it. Players trained with different
    ``FULL_OBSERVATION_OPTION`` values play one game, each group observing as its player was
    trained; any other difference between their task configs is refused."""
    first = players[0]
    for player in players[1:]:
        if player.task_name != first.task_name:
            raise ValueError(
                f"{first.source} was trained on {first.task_name!r} but {player.source} on {player.task_name!r}"
            )
        differing = sorted(
            key for key in {*first.task_config, *player.task_config}
            if key != FULL_OBSERVATION_OPTION and first.task_config.get(key) != player.task_config.get(key)
        )
        if differing:
            raise ValueError(
                f"{first.source} and {player.source} were trained on different {first.task_name!r} games: "
                f"{ {key: (first.task_config.get(key), player.task_config.get(key)) for key in differing} }"
            )
    task = task_config_registry[first.task_name].get_task(players_task_config(players))
    env = task.get_env_fun(num_envs=episodes, continuous_actions=True, seed=seed, device="cpu")()
    by_group = {player.group: player for player in players}
    groups = list(task.group_map(env))
    if sorted(by_group) != sorted(groups) or len(by_group) != len(players):
        env.close()
        raise ValueError(
            f"task {first.task_name!r} needs one policy per group {groups}; got groups "
            f"{[p.group for p in players]} from {[str(p.source) for p in players]}"
        )
    policy = TensorDictSequential(*(by_group[group].policy for group in groups))
    for module in policy.modules():
        if isinstance(module, RESTARTABLE_PLAYERS):
            module.restart()  # the same random draws in every game with this seed
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        played = env.rollout(max_steps=task.max_steps(env), policy=policy, break_when_any_done=False)
    env.close()
    return played


def exploration_scales(player: LoadedPolicy, others: Sequence[LoadedPolicy], episodes: int, seed: int) -> Optional[torch.Tensor]:
    """The scale of ``player``'s action distribution (BenchMARL's (group, "scale"), after its
    ``scale_mapping``) at every agent, action dimension and step of a game against ``others``
    played deterministically, as the tests play it; flat. None for a policy with no such scale
    (MADDPG's deterministic actors, whose exploration noise is not part of the policy)."""
    played = rollout_steps([player, *others], episodes, seed)
    key = (player.group, "scale")
    return played.get(key).flatten() if key in played.keys(True, True) else None


def play(pursuer: LoadedPolicy, evader: LoadedPolicy, episodes: int, seed: int) -> torch.Tensor:
    """Cumulative catches of each of ``episodes`` pursuit-evasion games, [episodes]."""
    _check_role(pursuer, "pursuer")
    _check_role(evader, "evader")
    return game_of(pursuer.task_name).metric(rollout([pursuer, evader], episodes, seed), pursuer.task_config)


def play_role(player: LoadedPolicy, others: Sequence[LoadedPolicy], role: str, episodes: int, seed: int) -> torch.Tensor:
    """The game's metric of each episode, ``role`` played by ``player`` and the other roles by
    ``others``, [episodes]."""
    _check_role(player, role)
    return game_of(player.task_name).metric(rollout([player, *others], episodes, seed), player.task_config)


@dataclass
class PairedComparison:
    role: str
    candidate: str
    challenged: str
    opponent: str
    result: PairedTestResult
    candidate_mean: float  # the metric's mean per episode
    challenged_mean: float
    metric: str = "catches"

    def to_row(self) -> dict:
        return {
            "role": self.role,
            "candidate": self.candidate,
            "challenged": self.challenged,
            "opponent": self.opponent,
            f"candidate_mean_{self.metric}": self.candidate_mean,
            f"challenged_mean_{self.metric}": self.challenged_mean,
            **self.result.to_dict(),
        }


def opponent_name(others: Sequence[LoadedPolicy]) -> str:
    """The fixed teams' architecture, or ``group:architecture`` pairs when they differ."""
    names = {other.model_name for other in others}
    if len(names) == 1:
        return names.pop()
    return "+".join(f"{other.group}:{other.model_name}" for other in others)


# Seed offsets of the reference tests ("is training better than ..."), apart from the episodes'
# seed so that a random reference player never replays a random opponent's actions: the
# reference player plays from seed + 1, random opponents from seed + 2, + 3, ...
REFERENCE_PLAYER_SEED_OFFSET = 1
RANDOM_OPPONENTS_SEED_OFFSET = 2


def compare_role(
    candidate: LoadedPolicy,
    challenged: LoadedPolicy,
    others: Sequence[LoadedPolicy],
    role: str,
    episodes: int = 500,
    seed: int = 0,
    alpha: float = 0.05,
) -> PairedComparison:
    """Candidate and challenged play ``role`` against the fixed ``others`` on the same episodes."""
    _check_role(challenged, role)
    game = game_of(candidate.task_name)
    ours = play_role(candidate, others, role, episodes, seed)
    theirs = play_role(challenged, others, role, episodes, seed)
    direction = _DIRECTION[game.higher_wins(role, candidate.task_config)]
    return PairedComparison(
        role=role,
        candidate=candidate.model_name,
        challenged=challenged.model_name,
        opponent=opponent_name(others),
        result=paired_test(ours, theirs, direction, alpha=alpha),
        candidate_mean=ours.float().mean().item(),
        challenged_mean=theirs.float().mean().item(),
        metric=game.metric_name,
    )


def compare_to_reference(
    trained: LoadedPolicy, reference: Callable[[LoadedPolicy, int], LoadedPolicy], others: Sequence[LoadedPolicy],
    role: str, episodes: int, seed: int, alpha: float = 0.05,
) -> PairedComparison:
    """``trained`` against the reference player built from it, ``reference(trained, seed +
    REFERENCE_PLAYER_SEED_OFFSET)`` (random actions, untrained weights, ...), in ``role``."""
    challenged = reference(trained, seed + REFERENCE_PLAYER_SEED_OFFSET)
    return compare_role(trained, challenged, others, role, episodes, seed, alpha)


def compare(
    candidate: LoadedPolicy,
    challenged: LoadedPolicy,
    opponent: LoadedPolicy,
    role: str,
    episodes: int = 500,
    seed: int = 0,
    alpha: float = 0.05,
) -> PairedComparison:
    """Pursuit evasion: candidate and challenged play ``role`` against ``opponent``."""
    if role not in ROLES:
        raise ValueError(f"role must be one of {ROLES}, got {role!r}")
    return compare_role(candidate, challenged, [opponent], role, episodes, seed, alpha)


def episode_metrics(after_step: TensorDictBase, task_config: Mapping) -> Dict[str, torch.Tensor]:
    """Perimeter game, per episode [episodes]: breaches, interceptions, detections, and each
    team's return (its team reward summed over the episode, ``return_<team>``)."""
    metrics = {event: perimeter_events(after_step, task_config, event) for event in ("breaches", "interceptions", "detections")}
    for team in roles_of(task_config):
        # one team reward, shared by the members: the first member's
        metrics[f"return_{team}"] = after_step[team, "reward"][..., 0, 0].sum(-1)
    return metrics


def load_policy_folder(
    folder: Path, architectures: Optional[Sequence[str]] = None, **load_options
) -> Dict[Tuple[str, str], LoadedPolicy]:
    """Every ``folder/<architecture>/<group>.pt`` (``policies/<algorithm>/<architecture>/``),
    keyed by (architecture, group): those of ``architectures``, each required, or of every
    subfolder holding ``*.pt`` files. ``load_options`` go to ``load_group_policy``.

    Each file is checked against its place, since a stray or mislabelled file would otherwise
    play in another's name: its model must be its folder's architecture, one file per group and
    architecture, one task and one algorithm in all, and that algorithm the folder's name when
    the name is an algorithm's (policies/mappo; policies/perimeter names none). Errors name the
    files."""
    folder = Path(folder)
    if architectures is None:
        directories = sorted(d for d in folder.iterdir() if d.is_dir() and any(d.glob("*.pt"))) if folder.is_dir() else []
        if not directories:
            raise FileNotFoundError(f"{folder} holds no <architecture>/<group>.pt policy files")
    else:
        directories = [folder / architecture for architecture in architectures]
    policies: Dict[Tuple[str, str], LoadedPolicy] = {}
    for directory in directories:
        files = sorted(directory.glob("*.pt")) if directory.is_dir() else []
        if not files:
            raise FileNotFoundError(f"no policy files for architecture {directory.name!r} in {directory}")
        for path in files:
            policy = load_group_policy(path, **load_options)
            if policy.model_name != directory.name:
                raise ValueError(
                    f"{path} holds a {policy.model_name!r} policy, but its folder {directory} is the "
                    f"{directory.name!r} architecture's: move the file to {folder / policy.model_name}"
                )
            key = directory.name, policy.group
            if key in policies:
                raise ValueError(
                    f"{policies[key].source} and {path} both hold the {policy.group!r} policy of "
                    f"{directory}: keep one (export_group_policies writes {policy.group}.pt)"
                )
            policies[key] = policy
    for kind in ("task_name", "algorithm"):
        found: Dict[str, list] = {}
        for policy in policies.values():
            found.setdefault(getattr(policy, kind), []).append(str(policy.source))
        if len(found) > 1:
            raise ValueError(f"the policies under {folder} differ in {kind}: {found}")
    algorithm = next(iter(policies.values())).algorithm
    if folder.name in algorithm_config_registry and folder.name != algorithm:
        raise ValueError(
            f"{folder} is named after the algorithm {folder.name!r}, but its policies were trained "
            f"with {algorithm!r}: {sorted(str(policy.source) for policy in policies.values())}"
        )
    return policies
