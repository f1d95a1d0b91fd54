"""A learning-rate schedule for BenchMARL experiments, as a callback: BenchMARL 1.5 keeps every
optimizer at ``experiment.lr`` for the whole run."""

from __future__ import annotations

from benchmarl.experiment.callback import Callback
from tensordict import TensorDictBase


class LinearLrDecay(Callback):
    """Every optimizer's learning rate (actors and critics) stays at the experiment's ``lr`` up to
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
                    group["lr"] = lr


def lr_decay_callbacks(iterations: int, final_fraction: float, start_iteration: int = 0) -> list[Callback]:
    """The callbacks an experiment adds for ``final_fraction``: none at 1.0 (BenchMARL's constant
    rate, so such runs stay bit-identical to plain BenchMARL), else one ``LinearLrDecay``."""
    if final_fraction == 1.0:
        return []
    return [LinearLrDecay(iterations, final_fraction, start_iteration)]
