"""What says why a MAPPO run descends or stalls, per iteration, as a BenchMARL callback: the
experiments record it beside their cost curves."""

from __future__ import annotations

from typing import Dict, List

import torch
from benchmarl.experiment.callback import Callback
from tensordict import TensorDictBase


class TrainingTrace(Callback):
    """Per iteration of a run that trains one group: over the collected batch (every agent and
    step, the sampled actions) the mean exploration scale and the mean reward; over the
    iteration's minibatch steps the mean of the critic's explained variance of the value targets
    (torchrl's ClipPPOLoss; near 0 when the critic predicts nothing, so the advantages are the
    raw returns' noise) and of the fraction of samples whose probability ratio the clip cut (near
    0 when the steps are small against the scale, high when PPO's clip is what bounds them)."""

    SERIES = ("mean_exploration_scale", "mean_reward", "explained_variance", "clip_fraction")

    def __init__(self):
        super().__init__()
        self.series: Dict[str, List[float]] = {name: [] for name in self.SERIES}

    def on_setup(self):
        groups = list(self.experiment.train_group_map)
        if len(groups) != 1:  # on_train_end runs once per group: the series would interleave them
            raise ValueError(f"TrainingTrace traces one trained group; this experiment trains {groups}")

    def on_batch_collected(self, batch: TensorDictBase):
        groups = list(self.experiment.group_map)
        scales = [batch.get((group, "scale")).flatten() for group in groups]
        rewards = [batch.get(("next", group, "reward")).flatten() for group in groups]
        self.series["mean_exploration_scale"].append(float(torch.cat(scales).mean()))
        self.series["mean_reward"].append(float(torch.cat(rewards).mean()))

    def on_train_end(self, training_td: TensorDictBase, group: str):
        for key in ("explained_variance", "clip_fraction"):
            self.series[key].append(float(training_td.get(key).mean()))
