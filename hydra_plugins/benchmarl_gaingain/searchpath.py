"""Hydra search-path plugin: makes ``model=attention_gain`` (and our tasks) visible to
``python -m benchmarl.run`` and registers the matching config classes in BenchMARL."""

from hydra.core.config_search_path import ConfigSearchPath
from hydra.plugins.search_path_plugin import SearchPathPlugin

from benchmarl_gaingain.plugin import register

register()


class GainGainSearchPathPlugin(SearchPathPlugin):
    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        search_path.append(provider="benchmarl-gaingain", path="pkg://benchmarl_gaingain.conf")
