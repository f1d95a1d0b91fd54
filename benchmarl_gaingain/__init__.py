"""benchmarl-gaingain: distributed nonlinear feedback gains (self-attention) for BenchMARL and VMAS.

Importing the package registers its models (``attention_gain``, ``radius_gnn``) and tasks
(``gaingain/...``) in BenchMARL's registries, so scripts, notebooks and BenchMARL's own tooling
find them by name; ``benchmarl.run`` gets them through the hydra plugin, which registers too.
"""

__version__ = "0.1.0"

from benchmarl_gaingain.plugin import register  # noqa: E402 (the version first: submodules may read it)

register()
