"""The Partner protocol: whatever fills one seat of the maze."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Partner(Protocol):
    """Fills one seat: reset at a trial's start, maps an observation to an action.

    ``act`` gets the seat's observation (8 floats, SI units, see
    ``coplay.physics.STATE_NAMES``) and returns an array of shape (1,) in
    [-1, 1]. ``observe`` sees each of the seat's transitions; learning
    partners learn from it, the rest keep the no-op default.

    Two optional hooks, with defaults in ``PartnerBase`` and used where
    present: ``step_info()`` says what the last ``act`` wants recorded
    (``intent``, the target angle in rad of a human or human model, and flags
    such as a replay running out), and ``describe()`` names the partner's
    kind and parameters for a recording's manifest.
    """

    name: str

    def reset(self, seat: str, *, seed: int | None = None) -> None: ...

    def act(self, observation: np.ndarray) -> np.ndarray: ...

    def observe(self, transition: dict[str, Any]) -> None:
        return None


def step_info(partner: Any) -> dict[str, Any]:
    """The partner's ``step_info()``, or nothing for a partner without the hook."""
    hook = getattr(partner, "step_info", None)
    return hook() if callable(hook) else {}


class PartnerBase:
    """Defaults for the optional parts of the protocol: no learning, nothing to record."""

    name = "partner"

    def observe(self, transition: dict[str, Any]) -> None:
        return None

    def step_info(self) -> dict[str, Any]:
        return {}

    def describe(self) -> dict[str, Any]:
        return {"kind": type(self).__name__.lower(), "name": self.name}


class Zero(PartnerBase):
    """Holds its axis still: the "other seat does nothing" baseline."""

    name = "zero"

    def reset(self, seat: str, *, seed: int | None = None) -> None:
        self.seat = seat

    def act(self, observation: np.ndarray) -> np.ndarray:
        return np.zeros(1, dtype=np.float32)


class Random(PartnerBase):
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
