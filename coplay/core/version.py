"""The version of coplay, and of the stack its numbers depend on, where every layer can read them cheaply."""

from __future__ import annotations

import platform
from importlib import metadata

__version__ = "0.1.0"

# The packages whose releases can change a measured number: the physics, the learning stack, the env APIs.
STACK = ("mujoco", "numpy", "torch", "torchrl", "tensordict", "gymnasium", "pettingzoo")


def stack_versions() -> dict[str, str]:
    """coplay's, Python's and each ``STACK`` package's installed version (from the metadata: nothing is imported).

    Every run, study and evaluation records this, so a number can be traced to the physics and learning
    stack that produced it; a package that is not installed reads "missing".
    """
    versions = {"coplay": __version__, "python": platform.python_version()}
    for name in STACK:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "missing"
    return versions
