"""This package's VMAS scenarios as BenchMARL tasks: ``task=gaingain/<name>``.

BenchMARL's ``VmasClass`` builds VMAS envs from scenario *names* inside the vmas package; our
scenarios live here, so ``GainGainClass`` hands VMAS a scenario object instead and otherwise
keeps VmasClass's specs and group map. The plugin adds :data:`TASKS` to BenchMARL's
``task_config_registry``, where ``benchmarl.run`` looks ``task=gaingain/...`` up.

Our scenarios observe structured keys (``own_state`` [X], ``neighbour_states`` [P, X], ...),
which BenchMARL's MLP cannot read, and their optimal values depend on the time left in the
game, which no observation holds. The tasks therefore also give BenchMARL a global ``state``:
every agent's ``own_state`` and the elapsed fraction of the horizon. Centralised critics with a
shared critic (MAPPO's default, MASAC, ...) read it, so the default MLP critic works.
"""

from __future__ import annotations

import copy
import importlib.resources
import math
from typing import Callable, Optional

import torch
from benchmarl.environments import Task, VmasClass
from benchmarl.utils import DEVICE_TYPING
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs import EnvBase, StepCounter, Transform
from torchrl.envs.libs.vmas import VmasEnv

from benchmarl_gaingain.tasks.lqr_game import LqrGameScenario

SCENARIOS = {"lqr_game": LqrGameScenario}
CONF = importlib.resources.files("benchmarl_gaingain.conf") / "task" / "gaingain"
STATE, STEP_COUNT = "state", "step_count"


class TeamState(Transform):
    """Writes ``state`` = [every agent's own_state / state_scale, step_count / horizon] (after a
    StepCounter). ``state_scale`` sizes the critic's input: a tanh MLP fed states far below 1 is
    nearly linear in them, and fits a value quadratic in them slowly."""

    def __init__(self, own_state_key, horizon: int, state_scale: float = 1.0):
        if isinstance(state_scale, bool) or not (
            isinstance(state_scale, (int, float)) and math.isfinite(state_scale) and state_scale > 0
        ):
            raise ValueError(f"critic_state_scale={state_scale!r}: expected a positive finite number")
        super().__init__(in_keys=[own_state_key, STEP_COUNT], out_keys=[STATE])
        self.horizon = horizon
        self.state_scale = state_scale

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        own_state = next_tensordict.get(self.in_keys[0])  # [*batch, n_agents, X]
        elapsed = next_tensordict.get(STEP_COUNT).to(own_state.dtype) / self.horizon  # [*batch, 1]
        return next_tensordict.set(STATE, torch.cat([own_state.flatten(-2) / self.state_scale, elapsed], dim=-1))

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        own_state = observation_spec[self.in_keys[0]]
        size = own_state.shape[-2] * own_state.shape[-1] + 1
        observation_spec[STATE] = Unbounded(
            shape=(*observation_spec.shape, size), dtype=own_state.dtype, device=own_state.device
        )
        return observation_spec


class ScenarioObjectClass(VmasClass):
    """BenchMARL's VmasClass with one of this package's scenario objects in place of a VMAS
    scenario name; subclasses say which scenario and which keyword arguments VMAS gets."""

    def make_scenario(self):
        return SCENARIOS[self.name.lower()]()

    def vmas_kwargs(self) -> dict:
        return copy.deepcopy(self.config)

    def get_env_fun(
        self,
        num_envs: int,
        continuous_actions: bool,
        seed: Optional[int],
        device: DEVICE_TYPING,
    ) -> Callable[[], EnvBase]:
        kwargs = self.vmas_kwargs()
        return lambda: VmasEnv(
            scenario=self.make_scenario(),
            num_envs=num_envs,
            continuous_actions=continuous_actions,
            seed=seed,
            device=device,
            categorical_actions=True,
            clamp_actions=True,
            **kwargs,
        )

    @staticmethod
    def env_name() -> str:
        return "gaingain"


class PackageTask(Task):
    """Base of this package's task enums; configs in ``conf/task/gaingain/<name>.yaml``."""

    def get_from_yaml(self, path: Optional[str] = None) -> ScenarioObjectClass:
        return super().get_from_yaml(str(path or CONF / f"{self.name.lower()}.yaml"))


class GainGainClass(ScenarioObjectClass):
    """Tasks whose scenario ends the game at its own horizon (a true termination, not a
    time-out, so VMAS gets no max_steps) and that give critics a global ``state``."""

    # Config keys that the transforms read and the VMAS scenario does not.
    TRANSFORM_KEYS = ("critic_state_scale",)

    def vmas_kwargs(self) -> dict:
        kwargs = super().vmas_kwargs()
        kwargs["horizon"] = kwargs.pop("max_steps")
        for key in self.TRANSFORM_KEYS:
            del kwargs[key]
        return kwargs

    def get_env_transforms(self, env: EnvBase) -> list[Transform]:
        (group,) = self.group_map(env)
        own_state = (group, "observation", "own_state")
        return [
            StepCounter(step_count_key=STEP_COUNT),
            TeamState(own_state, self.config["max_steps"], self.config["critic_state_scale"]),
        ]

    def observation_spec(self, env: EnvBase) -> Composite:
        observation_spec = super().observation_spec(env)
        del observation_spec[STATE], observation_spec[STEP_COUNT]
        return observation_spec

    def info_spec(self, env: EnvBase) -> Optional[Composite]:
        info_spec = super().info_spec(env)
        if info_spec is not None:
            del info_spec[STATE], info_spec[STEP_COUNT]
        return info_spec

    def state_spec(self, env: EnvBase) -> Composite:
        return Composite({STATE: env.full_observation_spec_unbatched[STATE]})

    def supports_discrete_actions(self) -> bool:
        return False

    def has_render(self, env: EnvBase) -> bool:
        # The agents' bodies carry no game state, so a VMAS frame would show nothing.
        return False



class GainGainTask(PackageTask):
    LQR_GAME = None

    @staticmethod
    def associated_class():
        return GainGainClass


TASKS = {f"{GainGainTask.env_name()}/{task.name.lower()}": task for task in GainGainTask}
