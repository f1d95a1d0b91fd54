"""Registration of this package's configs into BenchMARL's registries.

Hydra imports every module under ``hydra_plugins`` before composing a config, and may do so
more than once; `register` therefore only adds entries and is safe to call repeatedly. Any
import error propagates: a half-registered plugin would surface later as a confusing
"unknown model" error instead of the real cause.

`register` also sets glibc's malloc to keep freed memory (``allocator.py``): every BenchMARL
run in an environment with this plugin, whatever its model or task, then trains without paging
its activations in anew at every step, so runs compared with each other train alike. It adds
the bounded exploration scale ``bounded_sigmoid_1.0_2.0`` to tensordict's mappings
(``scale_mappings.py``), for ``algorithm.scale_mapping``.
"""

from benchmarl.environments import task_config_registry
from benchmarl.models import model_config_registry

from benchmarl_gaingain.allocator import keep_freed_memory
from benchmarl_gaingain.models.attention_gain import AttentionGainConfig
from benchmarl_gaingain.models.radius_gnn import RadiusGnnConfig
from benchmarl_gaingain.scale_mappings import register_scale_mappings
from benchmarl_gaingain.tasks.perimeter_defence import TASKS as PERIMETER_TASKS
from benchmarl_gaingain.tasks.registry import TASKS as STRUCTURED_TASKS
from benchmarl_gaingain.tasks.simple_tag_3v3 import SimpleTag3v3Task
from benchmarl_gaingain.tasks.unicycle_navigation import TASKS as NAVIGATION_TASKS

MODEL_CONFIGS = {"attention_gain": AttentionGainConfig, "radius_gnn": RadiusGnnConfig}
TASKS = {
    **STRUCTURED_TASKS,
    **NAVIGATION_TASKS,
    **PERIMETER_TASKS,
    "gaingain/simple_tag_3v3": SimpleTag3v3Task.SIMPLE_TAG_3V3,
}


def register() -> None:
    keep_freed_memory()
    register_scale_mappings()
    for registry, entries in ((model_config_registry, MODEL_CONFIGS), (task_config_registry, TASKS)):
        for name, entry in entries.items():
            registered = registry.setdefault(name, entry)
            if registered is not entry:
                raise RuntimeError(
                    f"BenchMARL name {name!r} is already registered to {registered!r}; "
                    f"benchmarl-gaingain expected to register {entry!r} under it"
                )
