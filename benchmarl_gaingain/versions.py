"""Versions of the packages that produced a result, written next to every result file."""

import platform
from importlib.metadata import PackageNotFoundError, version

PACKAGES = ("benchmarl-gaingain", "benchmarl", "torchrl", "tensordict", "vmas", "torch", "numpy", "scipy")


def package_versions() -> dict:
    found = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            found[name] = version(name)
        except PackageNotFoundError:
            found[name] = None
    return found
