"""Registration of this package's configs into BenchMARL's registries.

Hydra imports every module under ``hydra_plugins`` before composing a config, and may do so
more than once; `register` therefore only adds entries and is safe to call repeatedly. Any
import error propagates: a half-registered plugin would surface later as a confusing
"unknown model" error instead of the real cause.
"""

from benchmarl.models import model_config_registry

from benchmarl_gaingain.models.attention_gain import AttentionGainConfig

MODEL_CONFIGS = {"attention_gain": AttentionGainConfig}


def register() -> None:
    for name, config_class in MODEL_CONFIGS.items():
        registered = model_config_registry.setdefault(name, config_class)
        if registered is not config_class:
            raise RuntimeError(
                f"BenchMARL model name {name!r} is already registered to {registered!r}; "
                f"benchmarl-gaingain expected to register {config_class!r} under it"
            )
