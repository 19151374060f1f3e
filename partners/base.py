"""The simplest partners, and the Partner protocol's names where partners have always found them.

The protocol itself lives in ``coplay.play.partner`` (the play layer), so the play loop needs no partner.
"""

from __future__ import annotations

import numpy as np

from coplay.play.partner import Partner, PartnerBase, step_info

__all__ = ["Partner", "PartnerBase", "Random", "Zero", "step_info"]


class Zero(PartnerBase):
    """Holds its axis still: the "other seat does nothing" baseline."""

    name = "zero"

    def reset(self, seat: str, *, seed: int | None = None) -> None:
        self.seat = seat

    def act(self, observation: np.ndarray) -> np.ndarray:
        return np.zeros(1, dtype=np.float32)


class Random(PartnerBase):
    """Uniform random actions in [-1, 1], reproducible from the seed given at reset.

    Args:
        seed: seeds its random numbers until a ``reset`` gives another seed; None draws fresh entropy.
    """

    name = "random"

    def __init__(self, seed: int | None = None) -> None:
        self._rng = np.random.default_rng(seed)

    def reset(self, seat: str, *, seed: int | None = None) -> None:
        self.seat = seat
        if seed is not None:
            self._rng = np.random.default_rng(seed)

    def act(self, observation: np.ndarray) -> np.ndarray:
        return self._rng.uniform(-1.0, 1.0, size=1).astype(np.float32)
