"""The two kinds of numbers the frame's rules run on: one world's floats, or arrays of N worlds.

The rules of a control frame (the governor, the tray-frame state, the goal watch, the end of a trial) are written
once, over a namespace of the few operations where Python floats and numpy arrays differ: ``FLOATS`` for one world
(``MujocoTray``, ``MazeEnv``: Python floats are several times faster than numpy scalars there), ``ARRAYS`` for N
worlds at once (``BatchTray``, ``coplay.vector``). Arithmetic and comparisons are the operators themselves.

Each operation gives bit-equal results on a float and on an array's element, which is what keeps N batched worlds
bit for bit equal to N ``MazeEnv``\\ s: ``+ - * /`` and ``sqrt`` are IEEE-754's correctly rounded operations in
both. numpy's float64 ``cos`` and ``sin`` gave math's bits in every one of 285,000 samples on this project's
machines, but that depends on the numpy build and the CPU (numpy may take its own SIMD kernels):
``tests/test_vector_env.py`` and ``tests/test_batch_tray.py`` fail where they differ. There is deliberately no
``hypot``: Python's ``math.hypot`` and numpy's differ in the last bit about once in two hundred, so the rules
write ``sqrt(a * a + b * b)``. ``minimum`` and ``maximum`` of a NaN differ too (Python's keep their first
argument, numpy's give NaN): the rules put the number that may be NaN first. The booleans of ``FLOATS`` are
Python's (``&`` and ``|`` work on them; ``~`` does not, hence ``logical_not``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["ARRAYS", "FLOATS", "Arrays", "Floats", "Numbers"]


class Floats:
    """One world's numbers: Python floats and bools."""

    cos = staticmethod(math.cos)
    sin = staticmethod(math.sin)
    sqrt = staticmethod(math.sqrt)
    isfinite = staticmethod(math.isfinite)
    minimum = staticmethod(min)
    maximum = staticmethod(max)

    @staticmethod
    def where(condition: Any, chosen: Any, other: Any) -> Any:
        """``chosen`` if ``condition`` else ``other``."""
        return chosen if condition else other

    @staticmethod
    def clip(value: Any, low: Any, high: Any) -> Any:
        """``value`` within [low, high]; comparisons, so a NaN ``value`` stays NaN."""
        # Comparisons, not min/max or np.clip: this runs on the simulated tray's hot path, twice per control frame.
        if value < low:
            return low
        if value > high:
            return high
        return value

    @staticmethod
    def whole(value: Any) -> Any:
        """``value`` (>= 0) rounded down to an int."""
        return int(value)

    @staticmethod
    def logical_not(value: Any) -> Any:
        return not value

    @staticmethod
    def column(values: Any, k: int) -> float:
        """Number ``k`` of one world's row (a sequence or an array), as a Python float."""
        return float(values[k])


class Arrays:
    """N worlds' numbers: numpy float64 and bool arrays, elementwise."""

    cos = staticmethod(np.cos)
    sin = staticmethod(np.sin)
    sqrt = staticmethod(np.sqrt)
    isfinite = staticmethod(np.isfinite)
    minimum = staticmethod(np.minimum)
    maximum = staticmethod(np.maximum)
    logical_not = staticmethod(np.logical_not)

    @staticmethod
    def where(condition: Any, chosen: Any, other: Any) -> Any:
        """``chosen`` where ``condition``, else ``other``, elementwise (``np.where``)."""
        return np.where(condition, chosen, other)

    @staticmethod
    def clip(value: Any, low: Any, high: Any) -> Any:
        """``value`` within [low, high] elementwise, by the same comparisons as ``Floats.clip``."""
        return np.where(value < low, low, np.where(value > high, high, value))

    @staticmethod
    def column(values: Any, k: int) -> Any:
        """Column ``k`` of N worlds' rows, as float64 (a float32 column would keep float32 arithmetic)."""
        return values[:, k].astype(np.float64)

    @staticmethod
    def whole(value: Any) -> Any:
        """``value`` (>= 0) rounded down, as int64."""
        return value.astype(np.int64)


# The namespaces the rules take as ``numbers=``: any object with these operations will do.
Numbers = type[Floats] | type[Arrays]
FLOATS: Numbers = Floats
ARRAYS: Numbers = Arrays
