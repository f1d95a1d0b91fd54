"""The learning-rate callbacks: the rate every optimizer trains with, iteration by iteration, in
a real (tiny) BenchMARL run; the read-out D_W's own rate; bad arguments."""

import dataclasses

import pytest
import torch
from benchmarl.algorithms import MaddpgConfig, MappoConfig
from benchmarl.environments import VmasTask
from benchmarl.experiment import Callback, Experiment
from benchmarl.models import MlpConfig

from benchmarl_gaingain.lr_schedule import GainReadoutLr, LinearLrDecay, lr_decay_callbacks
from benchmarl_gaingain.models import AttentionGainConfig
from test_plugin import tiny_experiment_config


class LrRecorder(Callback):
    """The learning rate of every optimizer at each training step."""

    def __init__(self):
        super().__init__()
        self.rates = []

    def on_train_step(self, batch, group):
        self.rates.append(
            sorted({g["lr"] for opts in self.experiment.optimizers.values() for o in opts.values() for g in o.param_groups})
        )


def tiny_mappo_experiment(tmp_path, callbacks, iterations=4, model_config=None) -> Experiment:
    task = VmasTask.SIMPLE_TAG.get_from_yaml()
    task.config["max_steps"] = 10
    config = tiny_experiment_config(tmp_path)
    config.max_n_iters, config.lr = iterations, 1e-3
    return Experiment(
        task=task,
        algorithm_config=MappoConfig.get_from_yaml(),
        model_config=model_config or AttentionGainConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=0,
        config=config,
        callbacks=callbacks,
    )


def test_every_optimizer_follows_the_linear_schedule(tmp_path):
    recorder = LrRecorder()
    tiny_mappo_experiment(tmp_path, [LinearLrDecay(iterations=3, final_fraction=0.1), recorder]).run()
    steps_per_iteration = len(recorder.rates) // 4
    per_iteration = [recorder.rates[i * steps_per_iteration] for i in range(4)]
    # lr, halfway, the final fraction, and the final fraction after the schedule's end
    assert per_iteration == [[pytest.approx(r)] for r in (1e-3, 5.5e-4, 1e-4, 1e-4)]
    assert all(len(rates) == 1 for rates in recorder.rates), "actors and critics share the rate"


def test_a_constant_phase_then_the_linear_decay():
    decay = LinearLrDecay(iterations=11, final_fraction=0.5, start_iteration=6)
    rates = [decay.learning_rate(i, 1.0) for i in range(13)]
    assert rates == pytest.approx([1.0] * 7 + [0.875, 0.75, 0.625, 0.5, 0.5, 0.5])


@pytest.mark.parametrize(
    "iterations, final_fraction, start, message",
    [
        (0, 0.5, 0, "iterations=0"),
        (10, 0.0, 0, "final_fraction=0.0"),
        (10, 1.5, 0, "final_fraction=1.5"),
        (10, 0.5, 10, r"start_iteration=10: expected an int in \[0, iterations=10\)"),
        (10, 0.5, -1, "start_iteration=-1"),
    ],
)
def test_bad_arguments_name_the_value(iterations, final_fraction, start, message):
    with pytest.raises(ValueError, match=message):
        LinearLrDecay(iterations, final_fraction, start)



def test_experiments_add_a_schedule_only_when_the_rate_decays():
    assert lr_decay_callbacks(10, 1.0) == []
    (decay,) = lr_decay_callbacks(10, 0.25)
    assert isinstance(decay, LinearLrDecay)
    assert (decay.iterations, decay.final_fraction) == (10, 0.25)
    with pytest.raises(ValueError, match="final_fraction=0.0"):
        lr_decay_callbacks(10, 0.0)


def test_the_gain_readout_learns_at_its_fraction_of_the_rate_through_the_decay(tmp_path):
    recorder = LrRecorder()
    model = dataclasses.replace(AttentionGainConfig.get_from_yaml(), gain_layer_width=16)
    experiment = tiny_mappo_experiment(
        tmp_path, [GainReadoutLr(0.25), LinearLrDecay(iterations=3, final_fraction=0.1), recorder], model_config=model
    )
    for group, optimizers in experiment.optimizers.items():
        actor = experiment.algorithm.get_policy_for_loss(group)
        (gain_model,) = [m for m in actor.modules() if hasattr(m, "gain_net")]
        readout = gain_model.gain_net.layers[-1].output
        everything, slowed = optimizers["loss_objective"].param_groups
        # exactly D_W's weight and bias, and they are no longer in the first group
        assert {p.shape for p in slowed["params"]} == {readout.weight.shape, readout.bias.shape}
        assert readout.weight.shape[-2:] == (16, 2 * 4)  # 16 features to the U x X = 2 x 4 gain block
        assert len(everything["params"]) + 2 == len(list(actor.parameters()))
        assert not {id(p) for p in everything["params"]} & {id(p) for p in slowed["params"]}
        assert len(optimizers["loss_critic"].param_groups) == 1  # the critic keeps one rate
    before = {g: [p.detach().clone() for p in o["loss_objective"].param_groups[1]["params"]]
              for g, o in experiment.optimizers.items()}
    experiment.run()
    steps_per_iteration = len(recorder.rates) // 4
    per_iteration = [recorder.rates[i * steps_per_iteration] for i in range(4)]
    assert per_iteration == [pytest.approx([r * 0.25, r]) for r in (1e-3, 5.5e-4, 1e-4, 1e-4)]
    for group, optimizers in experiment.optimizers.items():  # the slowed parameters still train
        after = optimizers["loss_objective"].param_groups[1]["params"]
        assert any(not torch.equal(a, b) for a, b in zip(after, before[group]))


def test_gain_readout_needs_an_attention_gain_actor_and_a_fraction(tmp_path):
    with pytest.raises(ValueError, match="fraction=0.0"):
        GainReadoutLr(0.0)
    with pytest.raises(ValueError, match="has no attention_gain layers.*model=attention_gain"):
        tiny_mappo_experiment(tmp_path, [GainReadoutLr(0.5)], model_config=MlpConfig.get_from_yaml())
    task = VmasTask.SIMPLE_TAG.get_from_yaml()
    task.config["max_steps"] = 10
    with pytest.raises(ValueError, match=r"'loss_objective' \(MAPPO, IPPO\); group '\w+' has the optimizers \['loss_actor'"):
        Experiment(task=task, algorithm_config=MaddpgConfig.get_from_yaml(), model_config=AttentionGainConfig.get_from_yaml(),
                   critic_model_config=MlpConfig.get_from_yaml(), seed=0, config=tiny_experiment_config(tmp_path),
                   callbacks=[GainReadoutLr(0.5)])
