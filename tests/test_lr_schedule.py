"""The learning-rate schedule callback: the rate every optimizer trains with, iteration by
iteration, in a real (tiny) BenchMARL run, and bad arguments."""

import pytest
from benchmarl.algorithms import MappoConfig
from benchmarl.environments import VmasTask
from benchmarl.experiment import Callback, Experiment
from benchmarl.models import MlpConfig

from benchmarl_gaingain.lr_schedule import LinearLrDecay, lr_decay_callbacks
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


def test_every_optimizer_follows_the_linear_schedule(tmp_path):
    task = VmasTask.SIMPLE_TAG.get_from_yaml()
    task.config["max_steps"] = 10
    config = tiny_experiment_config(tmp_path)
    config.max_n_iters, config.lr = 4, 1e-3
    recorder = LrRecorder()
    Experiment(
        task=task,
        algorithm_config=MappoConfig.get_from_yaml(),
        model_config=AttentionGainConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=0,
        config=config,
        callbacks=[LinearLrDecay(iterations=3, final_fraction=0.1), recorder],
    ).run()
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
