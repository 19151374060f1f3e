"""Lazy package exports: a package's public names, each imported from its module on first use.

So ``import coplay.hardware`` or ``import coplay.analysis`` stays cheap (no natnet, ur_rtde, torch, pandas or
matplotlib) while ``coplay.hardware.URRobot`` still works.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping, Sequence
from typing import Any


def lazy_exports(
    package: str, modules: Mapping[str, Sequence[str]]
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """A module ``__getattr__`` and ``__dir__`` for ``package``, whose ``modules[m]`` names live in ``package.m``.

    A name found once is stored in the package, so the next lookup does not come here.
    """
    home = {name: module for module, names in modules.items() for name in names}

    def __getattr__(name: str) -> Any:
        module = home.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{module}"), name)
        setattr(sys.modules[package], name, value)
        return value

    def __dir__() -> list[str]:
        return sorted({*vars(sys.modules[package]), *home})

    return __getattr__, __dir__
