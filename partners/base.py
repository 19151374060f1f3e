"""The Partner protocol: whatever fills one seat of the maze."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Partner(Protocol):
    """Fills one seat: reset at a trial's start, maps an observation to an action.

    ``act`` gets the seat's observation (8 floats, SI units, see
    ``coplay.physics.STATE_NAMES``) and returns an array of shape (1,) in
    [-1, 1]. ``observe`` sees each transition; learning partners use it.
    """

    name: str

    def reset(self, seat: str, *, seed: int | None = None) -> None: ...

    def act(self, observation: np.ndarray) -> np.ndarray: ...

    def observe(self, transition: dict[str, Any]) -> None: ...


class Zero:
    """Holds its axis still: the "other seat does nothing" baseline."""

    name = "zero"

    def reset(self, seat: str, *, seed: int | None = None) -> None:
        self.seat = seat

    def act(self, observation: np.ndarray) -> np.ndarray:
        return np.zeros(1, dtype=np.float32)

    def observe(self, transition: dict[str, Any]) -> None:
        pass


class Random:
    """Uniform random actions in [-1, 1], reproducible from the seed given at reset."""

    name = "random"

    def __init__(self, seed: int | None = None) -> None:
        self._rng = np.random.default_rng(seed)

    def reset(self, seat: str, *, seed: int | None = None) -> None:
        self.seat = seat
        if seed is not None:
            self._rng = np.random.default_rng(seed)

    def act(self, observation: np.ndarray) -> np.ndarray:
        return self._rng.uniform(-1.0, 1.0, size=1).astype(np.float32)

    def observe(self, transition: dict[str, Any]) -> None:
        pass
