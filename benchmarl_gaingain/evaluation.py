"""Batched pursuit-evasion games between exported team policies, and the paper's paired test.

All episodes of a comparison run as one vectorized VMAS rollout. Candidate and challenged
play the same role against the same fixed opponent on environments built with the same seed,
so episode e starts from the same initial condition for both (simple_tag's dynamics are
deterministic and the policies act deterministically).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict

import torch
from benchmarl.environments import task_config_registry
from tensordict.nn import TensorDictSequential
from torchrl.envs.utils import ExplorationType, set_exploration_type

from benchmarl_gaingain.policy_io import LoadedPolicy
from benchmarl_gaingain.stats import cumulative_catches, paired_test, PairedTestResult, ROLES

# BenchMARL group playing each role, per task.
ROLE_GROUPS: Dict[str, Dict[str, str]] = {
    "vmas/simple_tag": {"pursuer": "adversary", "evader": "agent"},
    "gaingain/simple_tag_3v3": {"pursuer": "pursuer", "evader": "evader"},
}
OWN_POSITION = slice(2, 4)  # [own vel, own pos, ...] in both tasks' observations
DEFAULT_CATCH_RADIUS = 0.125


def role_groups(task_name: str) -> Dict[str, str]:
    if task_name not in ROLE_GROUPS:
        raise ValueError(f"no pursuer/evader roles known for task {task_name!r}; known: {sorted(ROLE_GROUPS)}")
    return ROLE_GROUPS[task_name]


def _check_role(policy: LoadedPolicy, role: str) -> None:
    expected = role_groups(policy.task_name)[role]
    if policy.group != expected:
        raise ValueError(
            f"{policy.source} is the policy of group {policy.group!r}; the {role} of task "
            f"{policy.task_name!r} is group {expected!r}"
        )


def play(pursuer: LoadedPolicy, evader: LoadedPolicy, episodes: int, seed: int) -> torch.Tensor:
    """Cumulative catches of each of ``episodes`` games, [episodes]."""
    _check_role(pursuer, "pursuer")
    _check_role(evader, "evader")
    if pursuer.task_name != evader.task_name:
        raise ValueError(
            f"{pursuer.source} was trained on {pursuer.task_name!r} but {evader.source} on {evader.task_name!r}"
        )
    groups = role_groups(pursuer.task_name)
    task = task_config_registry[pursuer.task_name].get_task(pursuer.task_config)
    env = task.get_env_fun(num_envs=episodes, continuous_actions=True, seed=seed, device="cpu")()
    policy = TensorDictSequential(pursuer.policy, evader.policy)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        rollout = env.rollout(max_steps=task.max_steps(env), policy=policy, break_when_any_done=False)
    env.close()
    after_step = rollout["next"]  # [episodes, steps, ...]: the states the catches are counted on
    return cumulative_catches(
        after_step[groups["pursuer"], "observation"][..., OWN_POSITION],
        after_step[groups["evader"], "observation"][..., OWN_POSITION],
        catch_radius=pursuer.task_config.get("catch_radius", DEFAULT_CATCH_RADIUS),
    )


@dataclass
class PairedComparison:
    role: str
    candidate: str
    challenged: str
    opponent: str
    result: PairedTestResult
    candidate_catches: float  # mean per episode
    challenged_catches: float

    def to_row(self) -> dict:
        return {
            "role": self.role,
            "candidate": self.candidate,
            "challenged": self.challenged,
            "opponent": self.opponent,
            "candidate_mean_catches": self.candidate_catches,
            "challenged_mean_catches": self.challenged_catches,
            **self.result.to_dict(),
        }


def compare(
    candidate: LoadedPolicy,
    challenged: LoadedPolicy,
    opponent: LoadedPolicy,
    role: str,
    episodes: int = 500,
    seed: int = 0,
    alpha: float = 0.05,
) -> PairedComparison:
    """Candidate and challenged play ``role`` against ``opponent`` on the same episodes."""
    if role not in ROLES:
        raise ValueError(f"role must be one of {ROLES}, got {role!r}")

    def catches(player: LoadedPolicy) -> torch.Tensor:
        pair = (player, opponent) if role == "pursuer" else (opponent, player)
        return play(*pair, episodes=episodes, seed=seed)

    ours, theirs = catches(candidate), catches(challenged)
    return PairedComparison(
        role=role,
        candidate=candidate.model_name,
        challenged=challenged.model_name,
        opponent=opponent.model_name,
        result=paired_test(ours, theirs, role, alpha=alpha),
        candidate_catches=ours.float().mean().item(),
        challenged_catches=theirs.float().mean().item(),
    )
