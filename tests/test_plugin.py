"""The plugin as a user meets it: hydra composition from an installed package, short training
runs through ``python -m benchmarl.run`` and BenchMARL's Python API, checkpoint reloads."""

import json
import subprocess
import sys
from pathlib import Path
from typing import Optional

import pytest
import torch
from benchmarl.algorithms import IddpgConfig, IppoConfig, IqlConfig, IsacConfig, MappoConfig, MasacConfig
from benchmarl.environments import VmasTask
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.models import MlpConfig, model_config_registry, SequenceModelConfig

from benchmarl_gaingain.models import activations, AttentionGainConfig
from benchmarl_gaingain.models.attention_gain import AttentionGain
from benchmarl_gaingain.plugin import register

TINY_EXPERIMENT = dict(
    max_n_iters=1,
    max_n_frames=None,
    on_policy_collected_frames_per_batch=100,
    on_policy_n_envs_per_worker=2,
    on_policy_n_minibatch_iters=1,
    on_policy_minibatch_size=50,
    off_policy_collected_frames_per_batch=100,
    off_policy_n_envs_per_worker=2,
    off_policy_n_optimizer_steps=2,
    off_policy_train_batch_size=32,
    off_policy_init_random_frames=0,
    evaluation=False,
    loggers=[],
    checkpoint_at_end=True,
    create_json=False,
)


# json spells None, booleans and lists the way hydra's override grammar reads them.
TINY_RUN = [f"experiment.{k}={json.dumps(v)}" for k, v in TINY_EXPERIMENT.items()] + ["task.max_steps=20"]


def compose(overrides):
    from hydra import compose as hydra_compose, initialize_config_module

    with initialize_config_module(config_module="benchmarl.conf", version_base=None):
        return hydra_compose(config_name="config", overrides=overrides, return_hydra_config=True)


def test_registration_is_idempotent():
    register()
    register()
    assert model_config_registry["attention_gain"] is AttentionGainConfig


def test_model_attention_gain_composes_and_defaults_to_mappo():
    from benchmarl.hydra_config import load_model_config_from_hydra

    cfg = compose(["model=attention_gain", "task=vmas/simple_tag"])
    assert cfg.hydra.runtime.choices.algorithm == "mappo"
    config = load_model_config_from_hydra(cfg.model)
    assert isinstance(config, AttentionGainConfig)
    assert list(config.num_cells) == [64, 64] and config.beta_class is activations.Tanh


def test_command_line_algorithm_wins_over_the_default():
    cfg = compose(["algorithm=maddpg", "model=attention_gain", "model@critic_model=attention_gain", "task=vmas/balance"])
    assert cfg.hydra.runtime.choices.algorithm == "maddpg"
    assert cfg.critic_model.name == "attention_gain"


def test_stock_config_is_unchanged_without_our_model():
    cfg = compose(["algorithm=ippo", "task=vmas/balance"])
    assert cfg.model.name == "mlp" and cfg.hydra.runtime.choices.algorithm == "ippo"


def test_attention_gain_as_a_layer_of_a_sequence():
    from benchmarl.hydra_config import load_model_config_from_hydra

    cfg = compose(
        [
            "algorithm=mappo",
            "task=vmas/simple_tag",
            "model=sequence",
            "model/layers@model.layers.l1=attention_gain",
            "model/layers@model.layers.l2=mlp",
            "model.intermediate_sizes=[8]",
        ]
    )
    config = load_model_config_from_hydra(cfg.model)
    assert isinstance(config, SequenceModelConfig)
    assert isinstance(config.model_configs[0], AttentionGainConfig)


def run_benchmarl(tmp_path: Path, *overrides: str, hydra_dir: Optional[Path] = None) -> subprocess.CompletedProcess:
    """``python -m benchmarl.run`` from a folder outside the repository; hydra's own folder is
    ``hydra_dir`` (default tmp_path/hydra)."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    return subprocess.run(
        [sys.executable, "-m", "benchmarl.run", *overrides, *TINY_RUN, f"experiment.save_folder={tmp_path}",
         f"hydra.run.dir={hydra_dir or tmp_path / 'hydra'}"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.mark.parametrize("algorithm", [None, "maddpg"])
def test_benchmarl_run_trains_and_checkpoint_reloads(tmp_path, algorithm):
    from benchmarl.hydra_config import reload_experiment_from_file

    overrides = ["model=attention_gain", "task=vmas/simple_tag"]
    if algorithm:
        overrides.insert(0, f"algorithm={algorithm}")
    done = run_benchmarl(tmp_path, *overrides)
    assert done.returncode == 0, done.stderr[-3000:]
    assert f"Algorithm: {algorithm or 'mappo'}" in done.stdout
    checkpoints = sorted(tmp_path.glob("*/checkpoints/checkpoint_*.pt"))
    assert checkpoints, f"no checkpoint under {tmp_path}"
    saved = torch.load(checkpoints[-1], weights_only=False)
    experiment = reload_experiment_from_file(str(checkpoints[-1]))
    reloaded = experiment.state_dict()
    policy_keys = [k for k in saved if k.startswith("loss_")]
    assert policy_keys
    for key in policy_keys:
        for name, value in saved[key].items():
            if torch.is_tensor(value):
                assert torch.equal(reloaded[key][name], value), (key, name)
    assert isinstance(experiment.model_config, AttentionGainConfig)


def run_and_assert_every_group_trained(experiment: Experiment) -> None:
    """Run the experiment and check that it trained: every group's policy parameters changed, and,
    where its loss holds more (a critic, a Q network), some of those changed too.

    ``n_iters_performed`` cannot show it: ``Experiment.run`` counts every iteration it loops
    through, whether or not an optimiser step moved anything."""
    before = {group: {name: p.detach().clone() for name, p in loss.named_parameters()}
              for group, loss in experiment.losses.items()}
    experiment.run()
    for group, loss in experiment.losses.items():
        policy = {id(p) for p in experiment.group_policies[group].parameters()}
        changed = {name for name, p in loss.named_parameters() if not torch.equal(before[group][name], p)}
        in_policy = {name for name, p in loss.named_parameters() if id(p) in policy}
        assert in_policy and changed & in_policy, f"{group}: no policy parameter changed"
        if set(before[group]) - in_policy:
            assert changed - in_policy, f"{group}: no critic parameter changed"


def tiny_simple_tag_run(tmp_path, algorithm, model, critic, seed=0, max_steps=20, config=None) -> Experiment:
    """One tiny training iteration on vmas/simple_tag with the given configs, checked to have trained."""
    task = VmasTask.SIMPLE_TAG.get_from_yaml()
    task.config["max_steps"] = max_steps
    experiment = Experiment(
        task=task,
        algorithm_config=algorithm,
        model_config=model,
        critic_model_config=critic,
        seed=seed,
        config=config or tiny_experiment_config(tmp_path),
    )
    run_and_assert_every_group_trained(experiment)
    return experiment


def tiny_experiment_config(tmp_path) -> ExperimentConfig:
    config = ExperimentConfig.get_from_yaml()
    for key, value in TINY_EXPERIMENT.items():
        setattr(config, key, value)
    config.checkpoint_at_end = False
    config.save_folder = str(tmp_path)
    return config


@pytest.mark.parametrize(
    "algorithm", [IppoConfig, IddpgConfig, MasacConfig, IsacConfig, IqlConfig], ids=lambda c: c.__name__
)
def test_other_algorithms_train_with_attention_gain_actor_and_critic(tmp_path, algorithm):
    config = tiny_experiment_config(tmp_path)
    # Ours as a Q critic starts at Q = 0 for every action (zero_init_gains), so a deterministic
    # actor gets no gradient until the critic has moved: two optimiser steps leave IDDPG's actor
    # exactly as it was, five do not
    config.off_policy_n_optimizer_steps = 5
    experiment = tiny_simple_tag_run(
        tmp_path, algorithm.get_from_yaml(), AttentionGainConfig.get_from_yaml(), AttentionGainConfig.get_from_yaml(),
        config=config,
    )
    assert experiment.n_iters_performed == 1  # and it trained: tiny_simple_tag_run checks


def test_sequence_with_attention_gain_first_trains(tmp_path):
    sequence = SequenceModelConfig(
        model_configs=[AttentionGainConfig.get_from_yaml(), MlpConfig.get_from_yaml()], intermediate_sizes=[8]
    )
    experiment = tiny_simple_tag_run(tmp_path, MappoConfig.get_from_yaml(), sequence, MlpConfig.get_from_yaml())
    for group, policy in experiment.group_policies.items():
        assert any(isinstance(m, AttentionGain) for m in policy.modules()), f"{group}: the sequence holds no attention_gain"
