"""Learning rates for BenchMARL experiments, as callbacks: BenchMARL 1.5 keeps every optimizer
at ``experiment.lr`` for the whole run, with one rate for every parameter."""

from __future__ import annotations

import argparse
from typing import Optional

from benchmarl.experiment.callback import Callback
from tensordict import TensorDictBase

from benchmarl_gaingain.models.attention_gain import AttentionGain

# The key a parameter group carries when it learns at a fraction of the experiment's lr
# (GainReadoutLr); LinearLrDecay scales every group's rate by it.
LR_FRACTION = "lr_fraction"


class LinearLrDecay(Callback):
    """Every optimizer's learning rate (actors and critics) stays at the experiment's ``lr`` (times
    the group's ``LR_FRACTION``, where GainReadoutLr set one) up to
    iteration ``start_iteration``, falls linearly from there to ``final_fraction * lr`` at
    iteration ``iterations - 1``, and stays there after. It is set before each iteration's
    training from the experiment's iteration counter, so a run resumed from a checkpoint stays on
    the schedule."""

    def __init__(self, iterations: int, final_fraction: float, start_iteration: int = 0):
        super().__init__()
        if not (isinstance(iterations, int) and iterations >= 1):
            raise ValueError(f"LinearLrDecay iterations={iterations!r}: expected an int >= 1")
        if not 0.0 < final_fraction <= 1.0:
            raise ValueError(f"LinearLrDecay final_fraction={final_fraction!r}: expected a fraction in (0, 1]")
        if not (isinstance(start_iteration, int) and 0 <= start_iteration < iterations):
            raise ValueError(
                f"LinearLrDecay start_iteration={start_iteration!r}: expected an int in [0, iterations={iterations})"
            )
        self.iterations = iterations
        self.final_fraction = final_fraction
        self.start_iteration = start_iteration

    def learning_rate(self, iteration: int, initial: float) -> float:
        decay_iterations = max(self.iterations - 1 - self.start_iteration, 1)
        progress = min(max(iteration - self.start_iteration, 0) / decay_iterations, 1.0)
        return initial * (1.0 - (1.0 - self.final_fraction) * progress)

    def on_batch_collected(self, batch: TensorDictBase):
        lr = self.learning_rate(self.experiment.n_iters_performed, self.experiment.config.lr)
        for optimizers in self.experiment.optimizers.values():
            for optimizer in optimizers.values():
                for group in optimizer.param_groups:
                    group["lr"] = lr * group.get(LR_FRACTION, 1.0)


def lr_decay_callbacks(iterations: int, final_fraction: float, start_iteration: int = 0) -> list[Callback]:
    """The callbacks an experiment adds for ``final_fraction``: none at 1.0 (BenchMARL's constant
    rate, so such runs stay bit-identical to plain BenchMARL), else one ``LinearLrDecay``."""
    if final_fraction == 1.0:
        return []
    return [LinearLrDecay(iterations, final_fraction, start_iteration)]


def check_decay_arguments(
    parser: argparse.ArgumentParser,
    final_fraction: Optional[float],
    decay_flag: str,
    decay_from: Optional[int],
    run_length: int,
    run_length_name: str,
) -> None:
    """The command-line checks of ``--lr-final-fraction`` and of the flag (``decay_flag``) that
    holds the decay's start, in the unit the experiment counts its run in (``run_length`` of
    ``run_length_name``); ``parser.error`` names the wrong value, as LinearLrDecay would later."""
    if final_fraction is not None and not 0.0 < final_fraction <= 1.0:
        parser.error(f"--lr-final-fraction {final_fraction}: expected a fraction in (0, 1]")
    if decay_from is None:
        return
    if (final_fraction or 1.0) == 1.0:
        parser.error(f"{decay_flag} needs --lr-final-fraction below 1: the rate is constant without it")
    if decay_from >= run_length:
        parser.error(f"{decay_flag} {decay_from}: expected fewer than {run_length_name}, {run_length}")


class GainReadoutLr(Callback):
    """The read-out D_W of attention_gain's last layer (eq:layers; its ``output`` map) learns at
    ``fraction`` times the experiment's lr, every other actor parameter at lr.

    Why: Adam moves each weight by about lr per step, so a gain read out of ``gain_layer_width``
    features moves up to that many times further per step than one read out of a single
    feature (results/lqr/README.md). At setup, each group's actor optimizer ("loss_objective")
    gets a second parameter group holding D_W's weight and bias; the critic is unchanged.
    With ``zero_init_gains`` D_W starts at zero, and then only D_W gets a gradient until it
    moves: a small fraction slows the whole start (on the LQR game, 1/8 never left zero control)."""

    def __init__(self, fraction: float):
        super().__init__()
        if not 0.0 < fraction <= 1.0:
            raise ValueError(f"GainReadoutLr fraction={fraction!r}: expected a fraction in (0, 1]")
        self.fraction = fraction

    def readout_parameters(self, group: str) -> list:
        """D_W's weight and bias: the ``output`` map of the last layer of the group's actor's
        attention_gain (the same tensors as its optimizer holds)."""
        actor = self.experiment.algorithm.get_policy_for_loss(group)
        models = [m for m in actor.modules() if isinstance(m, AttentionGain)]
        if not models:
            raise ValueError(
                f"GainReadoutLr: the actor of group {group!r} has no attention_gain layers; "
                "it needs model=attention_gain"
            )
        if len(models) > 1:
            raise ValueError(f"GainReadoutLr: the actor of group {group!r} has {len(models)} attention_gain models; expected one")
        return list(models[0].gain_net.layers[-1].output.parameters())

    def on_setup(self):
        for group, optimizers in self.experiment.optimizers.items():
            if "loss_objective" not in optimizers:
                raise ValueError(
                    f"GainReadoutLr splits the actor optimizer of PPO's losses, 'loss_objective' "
                    f"(MAPPO, IPPO); group {group!r} has the optimizers {sorted(optimizers)}"
                )
            optimizer = optimizers["loss_objective"]
            readout = {id(p) for p in self.readout_parameters(group)}
            (params_group,) = optimizer.param_groups  # BenchMARL's one group per optimizer
            rest = [p for p in params_group["params"] if id(p) not in readout]
            chosen = [p for p in params_group["params"] if id(p) in readout]
            if len(chosen) != len(readout):
                raise RuntimeError(
                    f"GainReadoutLr: {len(readout)} read-out parameters of group {group!r}, "
                    f"{len(chosen)} of them in its actor optimizer"
                )
            params_group["params"] = rest
            optimizer.add_param_group({"params": chosen, "lr": params_group["lr"] * self.fraction,
                                       LR_FRACTION: self.fraction})
