"""Exported team policies: one small file per BenchMARL group.

A policy file holds the group's trained policy weights together with everything needed to
rebuild the exact same BenchMARL policy module: task name and config, algorithm config,
model configs, and the frames it was trained for. Loading rebuilds a BenchMARL experiment
with a tiny collection budget (nothing is trained) and returns the group's policy, so
evaluation uses BenchMARL's own action heads (tanh-normal, deterministic tanh, ...).
BenchMARL checkpoints load through the same function.

Policy files are read with ``torch.load(weights_only=True)``: besides tensors and plain values,
the unpickler may only construct the classes of :data:`POLICY_FILE_GLOBALS`, so a policy file
from someone else cannot run code. A BenchMARL checkpoint is read the same way before BenchMARL
reloads it (``benchmarl.hydra_config.reload_experiment_from_file``): BenchMARL's own read of it uses
torch's default, ``weights_only=True`` since torch 2.6, but it also reads the run's configs beside
the checkpoint, and for a run without hydra unpickles its ``config.pkl`` with ``pickle``: reload
only checkpoints of runs you trust.

Three reference players stand in for a trained policy in the same games: ``untrained_like``
(the architecture with fresh weights), ``random_like`` (uniformly random actions within the
group's bounds, whatever the architecture) and ``sampled_like`` (the trained policy itself with
its actions sampled from its distribution, as in training, instead of deterministic).
"""

from __future__ import annotations

import copy
import pickle
import shutil
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import torch
import torch_geometric
from benchmarl.algorithms import algorithm_config_registry
from benchmarl.environments import task_config_registry
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.models import model_config_registry, SequenceModelConfig
from tensordict import TensorDictBase
from tensordict.nn import ProbabilisticTensorDictModule, TensorDictModuleBase
from torchrl.data import Bounded
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules.distributions import TanhNormal

from benchmarl_gaingain.models import activations
from benchmarl_gaingain.models.attention_gain import AttentionGain
from benchmarl_gaingain.output_files import atomic_paths
from benchmarl_gaingain.plugin import register

FORMAT = "benchmarl-gaingain/policy/1"
EXPECTED = f"a benchmarl-gaingain policy file ({FORMAT}) or a BenchMARL checkpoint"
# What load_group_policy reads of a policy file.
POLICY_KEYS = (
    "group",
    "task_name",
    "task_config",
    "algorithm_config",
    "model_config",
    "critic_model_config",
    "share_policy_params",
    "frames",
    "seed",
    "state_dict",
)
# The classes a policy file pickles besides tensors and plain values: BenchMARL's algorithm and
# model config dataclasses (ours included, registered above), and the layer, activation and
# graph convolution classes that model configs name. Unpickling can only construct these, never
# call a function that the file names.
register()
POLICY_FILE_GLOBALS = (
    *algorithm_config_registry.values(),
    *model_config_registry.values(),
    SequenceModelConfig,
    torch.nn.Linear,
    activations.Tanh,
    *(getattr(torch.nn.modules.activation, name) for name in torch.nn.modules.activation.__all__),
    *(getattr(torch_geometric.nn.conv, name) for name in torch_geometric.nn.conv.__all__
      if isinstance(getattr(torch_geometric.nn.conv, name), type)),
)



def _one(modules, kind, policy_name: str):
    found = [m for m in modules if isinstance(m, kind)]
    if len(found) != 1:
        raise ValueError(f"{policy_name}: expected one {kind.__name__} module, found {len(found)}")
    return found[0]


def attention_gain_actor(policy: TensorDictModuleBase, name: str = "policy") -> Tuple[AttentionGain, ProbabilisticTensorDictModule]:
    """The attention gain network and the TanhNormal head of a BenchMARL stochastic actor (as
    MAPPO builds it), for code that re-implements its deterministic action outside BenchMARL."""
    modules = list(policy.modules())
    model = _one(modules, AttentionGain, name)
    head = _one(modules, ProbabilisticTensorDictModule, name)
    if head.distribution_class is not TanhNormal or set(head.distribution_kwargs) - {"low", "high"}:
        raise ValueError(
            f"{name}: expected BenchMARL's TanhNormal head with low/high only (MAPPO's actor), got "
            f"{head.distribution_class.__name__} with {sorted(head.distribution_kwargs)}"
        )
    return model, head


def model_name(model_config) -> str:
    """The BenchMARL registry name of a model config ("mlp", "attention_gain", ...)."""
    for name, config_class in model_config_registry.items():
        if type(model_config) is config_class:
            return name
    return type(model_config).__name__


# A task option listing the teams that observe every agent (tasks/simple_tag_3v3.py); a model
# trained with it is another architecture, "<model>_global" (the paper's centralized MLP).
FULL_OBSERVATION_OPTION = "full_observation_teams"


def architecture_name(model_config, task_config: Dict[str, Any], groups: Sequence[str]) -> str:
    """The architecture ``groups`` (one policy's, or a run's) are filed and reported under: the
    model's registry name, with "_relay" when the attention gain relays teammates' observations
    and "_global" when those groups observed every agent. A run whose groups differ in that is
    refused: its teams are two architectures, which one folder cannot hold."""
    listed = set(groups) & set(task_config.get(FULL_OBSERVATION_OPTION) or ())
    if listed and listed != set(groups):
        raise ValueError(
            f"{FULL_OBSERVATION_OPTION}={list(task_config[FULL_OBSERVATION_OPTION])} covers only some of the "
            f"groups {sorted(groups)}: their policies are different architectures; list every group or none"
        )
    relay = "_relay" if getattr(model_config, "relay_teammates", False) else ""
    return model_name(model_config) + relay + ("_global" if listed else "")


def task_name(experiment: Experiment) -> str:
    return f"{type(experiment.task).env_name()}/{experiment.task.name.lower()}"


def algorithm_name(algorithm_config) -> str:
    """"mappo", "maddpg", ... of an algorithm config."""
    return type(algorithm_config).__name__.removesuffix("Config").lower()


def _global_name(allowed: type) -> str:
    return f"{allowed.__module__}.{allowed.__qualname__}"


def refused_globals(path: Path) -> List[str]:
    """The functions and classes that the pickle of a ``torch.save`` file names and that
    :func:`read_policy_or_checkpoint` would refuse (a static scan: nothing of the file runs)."""
    allowed = {_global_name(allowed) for allowed in POLICY_FILE_GLOBALS}
    return sorted(set(torch.serialization.get_unsafe_globals_in_checkpoint(path)) - allowed)


def read_policy_or_checkpoint(path: Path) -> Any:
    """What a policy file or BenchMARL checkpoint holds, read with ``weights_only=True``; a file
    that pickles anything else, or cannot be read, is a ValueError naming it and what was expected.

    Tensors are memory-mapped (``mmap``): telling a checkpoint by its keys reads little of it,
    even one that holds an off-policy replay buffer."""
    try:
        with torch.serialization.safe_globals(list(POLICY_FILE_GLOBALS)):
            return torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except pickle.UnpicklingError as error:
        try:
            refused = refused_globals(path)
        except (ValueError, RuntimeError):  # not a zip file that torch.save wrote: nothing to scan
            refused = []
        if refused:
            raise ValueError(
                f"{path} is refused: it pickles {', '.join(refused)}, which {EXPECTED} never holds "
                "(a file that names other functions or classes could run code when loaded)"
            ) from error
        raise ValueError(f"{path} is not {EXPECTED}: torch.load cannot read it with weights_only=True") from error
    except Exception as error:  # a damaged file: RuntimeError (broken zip), EOFError (empty), KeyError, ...
        raise ValueError(f"{path} is not {EXPECTED}: it cannot be read ({type(error).__name__}: {error})") from error


def is_checkpoint(payload: Any) -> bool:
    return isinstance(payload, dict) and "state" in payload and any(str(key).startswith("loss_") for key in payload)


def read_checkpoint(path: Path) -> Dict[str, Any]:
    """A BenchMARL checkpoint's contents (:func:`read_policy_or_checkpoint`); any other file is a
    ValueError naming it."""
    payload = read_policy_or_checkpoint(path)
    if not is_checkpoint(payload):
        raise ValueError(f"{path} is not a BenchMARL checkpoint (a dict with 'state' and 'loss_<group>' entries)")
    return payload


def reload_checkpoint(path: Path) -> Experiment:
    """The experiment of a BenchMARL checkpoint, reloaded by BenchMARL once our own read
    (:func:`read_checkpoint`) has found it a readable checkpoint.

    BenchMARL rebuilds a reloaded experiment in the run's own folder (or in the run's
    ``save_folder``), rewriting its config.pkl and its logger's hparams (with ``restore_file``
    set to the checkpoint). So that reading a run leaves it as it was, the reload here runs on a
    mirror of it in a temporary folder, with ``save_folder`` unset: the checkpoint linked, and
    the configs BenchMARL reads beside it (the hydra folder at most three levels up, as BenchMARL
    looks for it, or else the run's config.pkl) copied."""
    from benchmarl.hydra_config import reload_experiment_from_file
    from omegaconf import OmegaConf

    read_checkpoint(path)
    path = Path(path).resolve()
    hydra = next((folder / ".hydra" for folder in path.parents[:3] if (folder / ".hydra").is_dir()), None)
    with tempfile.TemporaryDirectory(prefix="benchmarl_gaingain_reload_") as scratch:
        # Two levels below the scratch folder: BenchMARL saves into the checkpoint's third parent.
        mirror_root = Path(scratch) / "mirror" / "run"
        run_root = hydra.parent if hydra is not None else path.parents[1]
        mirror = mirror_root / path.relative_to(run_root)
        mirror.parent.mkdir(parents=True)
        mirror.symlink_to(path)
        if hydra is None:
            shutil.copy(run_root / "config.pkl", mirror_root / "config.pkl")
            return Experiment.reload_from_file(str(mirror), experiment_patch={"save_folder": None})
        shutil.copytree(hydra, mirror_root / ".hydra")
        config = OmegaConf.load(mirror_root / ".hydra" / "config.yaml")
        config.experiment.save_folder = None
        OmegaConf.save(config, mirror_root / ".hydra" / "config.yaml")
        return reload_experiment_from_file(str(mirror))


@dataclass
class LoadedPolicy:
    group: str
    task_name: str
    task_config: Dict[str, Any]
    algorithm: str
    model_name: str  # the architecture: architecture_name(model config, task config)
    frames: int
    policy: TensorDictModuleBase  # BenchMARL's collection policy of the group
    experiment: Experiment  # the rebuilt experiment: its env specs, group map, seed
    source: Path


def export_group_policies(experiment: Experiment, out_dir: Path) -> Dict[str, Path]:
    """Writes ``<out_dir>/<group>.pt`` for every group of ``experiment``: all of them or, on any
    error, none. A policy whose configs pickle a class that :func:`load_group_policy` would refuse
    is an error here, not when it is loaded."""
    paths = {group: Path(out_dir) / f"{group}.pt" for group in experiment.group_policies}
    with atomic_paths(paths.values()) as temporaries:
        for (group, policy), temporary in zip(experiment.group_policies.items(), temporaries):
            _save_group_policy(experiment, group, policy, temporary)
            refused = refused_globals(temporary)
            if refused:
                raise ValueError(
                    f"the policy of group {group!r} for {paths[group]} pickles {', '.join(refused)}, which "
                    "load_group_policy refuses; add them to policy_io.POLICY_FILE_GLOBALS if unpickling "
                    "them only constructs objects"
                )
    return paths


def _save_group_policy(experiment: Experiment, group: str, policy: TensorDictModuleBase, path: Path) -> None:
    torch.save(
        {
            "format": FORMAT,
            "group": group,
            "task_name": task_name(experiment),
            "task_config": copy.deepcopy(experiment.task.config),
            "algorithm_config": experiment.algorithm_config,
            "model_config": experiment.model_config,
            "critic_model_config": experiment.critic_model_config,
            "share_policy_params": experiment.config.share_policy_params,
            "frames": experiment.total_frames,
            "iterations": experiment.n_iters_performed,
            "seed": experiment.seed,
            "state_dict": policy.state_dict(),
        },
        path,
    )


def _evaluation_only_config(share_policy_params: bool) -> ExperimentConfig:
    config = ExperimentConfig.get_from_yaml()
    config.share_policy_params = share_policy_params
    config.max_n_iters = 0
    config.max_n_frames = None  # with both set BenchMARL warns, at every load, that the run stops after 0 iterations
    config.evaluation = False
    config.loggers = []
    config.checkpoint_at_end = False
    config.create_json = False
    config.on_policy_collected_frames_per_batch = config.off_policy_collected_frames_per_batch = 10
    config.on_policy_n_envs_per_worker = config.off_policy_n_envs_per_worker = 1
    return config


def _evaluation_experiment(config: ExperimentConfig, scratch: Optional[Path], **experiment_arguments) -> Experiment:
    """An experiment built to play, not to train: BenchMARL writes its config.pkl into a folder
    of ``scratch`` when it builds it and reads nothing there afterwards (no loggers, no
    checkpoints), so without a ``scratch`` that folder is a temporary one, removed once built."""
    config = copy.copy(config)
    if scratch is not None:
        Path(scratch).mkdir(parents=True, exist_ok=True)
        config.save_folder = str(scratch)
        return Experiment(config=config, **experiment_arguments)
    with tempfile.TemporaryDirectory(prefix="benchmarl_gaingain_load_") as folder:
        config.save_folder = folder
        return Experiment(config=config, **experiment_arguments)


def load_group_policy(
    path: Path,
    *,
    group: Optional[str] = None,
    expected_task: Optional[str] = None,
    task_overrides: Optional[Dict[str, Any]] = None,
    scratch: Optional[Path] = None,
) -> LoadedPolicy:
    """Loads an exported policy file, or a BenchMARL checkpoint (then ``group`` is required).

    ``task_overrides`` change the task config for evaluation (e.g. more agents, a number of
    environments), never the policy. ``scratch`` is where BenchMARL writes the rebuilt
    experiment's folder; by default a temporary folder that the load removes. Errors name the
    file and what was expected.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"policy file {path} does not exist")
    payload = read_policy_or_checkpoint(path)
    if isinstance(payload, dict) and "format" in payload:
        meta = _policy_file_meta(path, payload, group)
    elif is_checkpoint(payload):
        meta = _checkpoint_meta(path, group)
    else:
        raise ValueError(f"{path} is neither a benchmarl-gaingain policy file ({FORMAT}) nor a BenchMARL checkpoint")
    if expected_task is not None and meta["task_name"] != expected_task:
        raise ValueError(f"{path} was trained on task {meta['task_name']!r}, expected {expected_task!r}")
    if meta["task_name"] not in task_config_registry:
        raise ValueError(f"{path}: task {meta['task_name']!r} is not registered in BenchMARL")

    task_config = {**meta["task_config"], **(task_overrides or {})}
    experiment = _evaluation_experiment(
        _evaluation_only_config(meta["share_policy_params"]),
        scratch,
        task=task_config_registry[meta["task_name"]].get_task(task_config),
        algorithm_config=meta["algorithm_config"],
        model_config=meta["model_config"],
        critic_model_config=meta["critic_model_config"],
        seed=meta["seed"],
    )
    if meta["group"] not in experiment.group_policies:
        raise ValueError(
            f"{path}: group {meta['group']!r} is not a group of task {meta['task_name']!r} "
            f"(groups: {sorted(experiment.group_policies)})"
        )
    policy = experiment.group_policies[meta["group"]]
    policy.load_state_dict(meta["state_dict"])
    return LoadedPolicy(
        group=meta["group"],
        task_name=meta["task_name"],
        task_config=task_config,
        algorithm=algorithm_name(meta["algorithm_config"]),
        model_name=architecture_name(meta["model_config"], meta["task_config"], [meta["group"]]),
        frames=meta["frames"],
        policy=policy,
        experiment=experiment,
        source=path,
    )


def _policy_file_meta(path: Path, payload: Dict[str, Any], group: Optional[str]) -> Dict[str, Any]:
    if payload["format"] != FORMAT:
        raise ValueError(f"{path} is a policy file of format {payload['format']!r}; expected {FORMAT}")
    missing = [key for key in POLICY_KEYS if key not in payload]
    if missing:
        raise ValueError(f"{path} is not a complete {FORMAT} policy file: it lacks {', '.join(missing)}")
    if group is not None and group != payload["group"]:
        raise ValueError(f"{path} holds the policy of group {payload['group']!r}, expected group {group!r}")
    return payload


def _checkpoint_meta(path: Path, group: Optional[str]) -> Dict[str, Any]:
    """The policy file's entries of a checkpoint that :func:`read_policy_or_checkpoint` has read."""
    if group is None:
        raise ValueError(f"{path} is a BenchMARL checkpoint: name the group to load")
    experiment = reload_checkpoint(path)
    if group not in experiment.group_policies:
        raise ValueError(f"{path}: no group {group!r} (groups: {sorted(experiment.group_policies)})")
    return {
        "group": group,
        "task_name": task_name(experiment),
        "task_config": experiment.task.config,
        "algorithm_config": experiment.algorithm_config,
        "model_config": experiment.model_config,
        "critic_model_config": experiment.critic_model_config,
        "share_policy_params": experiment.config.share_policy_params,
        "frames": experiment.total_frames,
        "seed": experiment.seed,
        "state_dict": experiment.group_policies[group].state_dict(),
    }


def untrained_like(trained: LoadedPolicy, seed: int) -> LoadedPolicy:
    """The same architecture, task and algorithm with freshly initialised weights (frames 0):
    the baseline that tells whether training did anything."""
    experiment = _evaluation_experiment(
        trained.experiment.config,
        None,
        task=trained.experiment.task,
        algorithm_config=trained.experiment.algorithm_config,
        model_config=trained.experiment.model_config,
        critic_model_config=trained.experiment.critic_model_config,
        seed=seed,
    )
    return replace(
        trained,
        frames=0,
        policy=experiment.group_policies[trained.group],
        experiment=experiment,
        source=Path(f"untrained:{trained.source}"),
    )


class UniformRandomActions(TensorDictModuleBase):
    """A group's actions drawn uniformly within its bounds at every step, for every
    environment and agent at once, from a generator of its own seeded with ``seed``.

    torchrl's ``RandomPolicy`` is not used: it draws from torch's global generator (seeding
    it would reseed the caller's stream), draws one action of the spec's shape [agents,
    actions] instead of one per environment of the rollout, and is not a TensorDictModule
    that a TensorDictSequential of group policies can hold. The draws come in a fixed number
    per step, so one seed replays the same actions; VMAS keeps its own random state apart,
    so the scenario's draws are the same as with any other player. ``restart`` rewinds the
    stream to the seed: every game of ``evaluation.rollout`` starts there, so a random fixed
    opponent plays the same actions against both sides of a paired comparison.
    """

    def __init__(self, group: str, action_spec: Bounded, seed: int):
        super().__init__()
        if not isinstance(action_spec, Bounded):
            raise ValueError(
                f"a random player for group {group!r} needs a bounded action spec (continuous actions), "
                f"got {type(action_spec).__name__}"
            )
        self.in_keys = []  # the actions depend on nothing but the generator
        self.out_keys = [(group, "action")]
        self.register_buffer("low", action_spec.space.low.clone())
        self.register_buffer("high", action_spec.space.high.clone())
        self.seed = seed
        self.generator = torch.Generator().manual_seed(seed)

    def restart(self) -> None:
        self.generator.manual_seed(self.seed)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        # [*environments, agents, actions]; the bounds broadcast over the environments
        unit = torch.rand((*tensordict.batch_size, *self.low.shape), generator=self.generator, dtype=self.low.dtype)
        return tensordict.set(self.out_keys[0], self.low + (self.high - self.low) * unit)


def random_like(trained: LoadedPolicy, seed: int) -> LoadedPolicy:
    """A player of ``trained``'s group, task and action bounds whose actions are uniformly
    random (``UniformRandomActions``, frames 0, model name "random"): the baseline of "better
    than random". Each game it plays starts its stream from ``seed`` again."""
    action_spec = trained.experiment.action_spec[trained.group, "action"]
    return replace(
        trained,
        model_name="random",
        frames=0,
        policy=UniformRandomActions(trained.group, action_spec, seed),
        source=Path(f"random:{trained.source}"),
    )


def random_teams(teams: list, seed: int) -> list:
    """A random player for each of ``teams``, seeded seed, seed + 1, ... in order."""
    return [random_like(team, seed + index) for index, team in enumerate(teams)]


class SampledActions(TensorDictModuleBase):
    """A stochastic group policy whose actions are sampled (``ExplorationType.RANDOM``) even in a
    deterministic rollout: the policy as it played in training.

    Each call samples under a seed drawn from a generator of its own (torch's global stream is
    forked, not reseeded), so one seed replays the same samples for the same inputs;
    ``restart`` rewinds it, as for ``UniformRandomActions``.
    """

    def __init__(self, policy: TensorDictModuleBase, seed: int):
        super().__init__()
        self.policy = policy
        self.in_keys = list(policy.in_keys)
        self.out_keys = list(policy.out_keys)
        self.seed = seed
        self.generator = torch.Generator().manual_seed(seed)

    def restart(self) -> None:
        self.generator.manual_seed(self.seed)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        step_seed = int(torch.randint(2**62, (), generator=self.generator))
        with torch.random.fork_rng(devices=[]), set_exploration_type(ExplorationType.RANDOM):
            torch.default_generator.manual_seed(step_seed)  # the CPU stream only: fork_rng restores it
            return self.policy(tensordict)


# Reference players that replay their draws from their seed at every game (evaluation.rollout restarts them).
RESTARTABLE_PLAYERS = (UniformRandomActions, SampledActions)


def sampled_like(trained: LoadedPolicy, seed: int) -> LoadedPolicy:
    """``trained`` with its actions sampled as in training (``SampledActions``, model name
    "sampled <architecture>"): MAPPO-like policies draw from their action distribution, MADDPG's
    deterministic actors add their exploration noise at the level training reached. The baseline
    that tells whether the deterministic action the paired tests play is as good as the policy
    that was trained."""
    return replace(
        trained,
        model_name=f"sampled {trained.model_name}",
        policy=SampledActions(trained.policy, seed),
        source=Path(f"sampled:{trained.source}"),
    )
