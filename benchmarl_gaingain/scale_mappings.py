"""A bounded exploration scale for BenchMARL's stochastic actors (``algorithm.scale_mapping``).

BenchMARL's MAPPO maps an actor's scale output through ``biased_softplus_1.0``: 1.0 at an output
of 0, with no upper bound. In self-play the scale can then grow without limit: the 3v3 MAPPO
GNN evaders committed when issue 20 was filed had a median scale of 66, and the committed
450k-frame MLP evaders reach 12.6 at their 95th percentile (median 0.70; `eval/paired_test.py
--against-sampled` reports it), where TanhNormal's actions are random +-1 and the deterministic
action the tests play no longer says what the trained policy does. ``bounded_sigmoid_1.0_2.0``
is the same 1.0 at an output of 0 (so every actor starts as with BenchMARL's default), with the
default's lower bound 0.01 and an upper bound of 2.0:

    scale(x) = 0.01 + (2.0 - 0.01) * sigmoid(x + shift),   shift such that scale(0) = 1.0

A smooth bound, not a clamp: a clamped scale has no gradient past the bound, so its output could
drift there and never come back. Select it for any MAPPO (or IPPO) run, every architecture alike:

    python -m benchmarl.run algorithm=mappo algorithm.scale_mapping=bounded_sigmoid_1.0_2.0 ...

The name is added to tensordict's mappings when this package registers itself with BenchMARL:
on import (``policy_io``, ``export_policies`` and ``eval/`` import it) and by the hydra plugin,
which hydra loads for ``python -m benchmarl.run`` and for BenchMARL's hydra reloads
(``benchmarl.hydra_config.reload_experiment_from_file``). A process that reloads a run without
hydra and without importing this package (``Experiment.reload_from_file`` on a run of BenchMARL's
own task and model) does not know the name: import ``benchmarl_gaingain`` first.
"""

from __future__ import annotations

import math
from typing import Dict

import torch
from tensordict.nn import add_custom_mapping
from tensordict.nn.utils import mappings
from torch import nn, Tensor


class BoundedScale(nn.Module):
    """min_val + (max_val - min_val) sigmoid(x + shift), equal to ``value_at_zero`` at x = 0."""

    def __init__(self, value_at_zero: float, max_val: float, min_val: float = 0.01):
        super().__init__()
        if not 0 < min_val < value_at_zero < max_val:
            raise ValueError(
                f"BoundedScale needs 0 < min_val < value_at_zero < max_val; got min_val={min_val}, "
                f"value_at_zero={value_at_zero}, max_val={max_val}"
            )
        self.value_at_zero, self.min_val, self.max_val = value_at_zero, min_val, max_val
        fraction = (value_at_zero - min_val) / (max_val - min_val)
        self.shift = math.log(fraction / (1 - fraction))

    @property
    def name(self) -> str:
        """Its scale_mapping name (the default lower bound is not in it)."""
        return f"bounded_sigmoid_{self.value_at_zero}_{self.max_val}"

    def forward(self, x: Tensor) -> Tensor:
        return torch.sigmoid(x + self.shift) * (self.max_val - self.min_val) + self.min_val

    def extra_repr(self) -> str:
        return f"value_at_zero={self.value_at_zero}, min_val={self.min_val}, max_val={self.max_val}"


SCALE_MAPPINGS: Dict[str, BoundedScale] = {mapping.name: mapping for mapping in (BoundedScale(1.0, 2.0),)}


def register_scale_mappings() -> None:
    """Adds ``SCALE_MAPPINGS`` to tensordict's mappings; safe to call repeatedly, also after a
    reload of this module (an equal mapping under the name is kept). A name that already maps to
    something else is an error, not a silent replacement."""
    for name, mapping in SCALE_MAPPINGS.items():
        try:
            registered = mappings(name)
        except NotImplementedError:  # tensordict's answer for an unknown name
            registered = None
        if registered is None:
            add_custom_mapping(name, mapping)
        elif repr(registered) != repr(mapping):  # the class name and its bounds
            raise RuntimeError(
                f"scale mapping {name!r} is already registered with tensordict as {registered!r}; "
                f"benchmarl-gaingain expected to register {mapping!r} under it"
            )
