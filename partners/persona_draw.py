"""PersonaDraw: a different person each trial, drawn from a set of personas (fictitious co-play's idea).

An agent trained next to one partner learns that partner's habits; one trained
next to a new partner each trial has to learn what works with any of them.
The draw follows the trial's seed, so a seeded run meets the same people in
the same order.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from coplay.core.config import MazeConfig
from coplay.core.errors import ConfigError
from coplay.env import check_seat
from coplay.play.partner import PartnerDescription, StepInfo
from partners.base import PartnerBase
from partners.scripted import PERSONAS, ScriptedHuman


class PersonaDraw(PartnerBase):
    """At each ``reset`` one of ``personas`` (names in ``PERSONAS``) takes the seat, drawn by the trial's seed."""

    def __init__(self, personas: Sequence[str], *, config: MazeConfig | None = None, seed: int | None = None) -> None:
        if not personas:
            raise ConfigError(f"PersonaDraw needs at least one persona, from {', '.join(PERSONAS)}")
        self.people = [ScriptedHuman(name, config=config) for name in personas]
        self.name = "personas(" + ",".join(personas) + ")"
        self._rng = np.random.default_rng(seed)
        self.current = self.people[0]

    def reset(self, seat: str, *, seed: int | None = None) -> None:
        check_seat(seat)
        rng = np.random.default_rng(seed) if seed is not None else self._rng
        self.current = self.people[int(rng.integers(len(self.people)))]
        # The person's own noise follows a seed drawn after the choice, so who and how are independent.
        self.current.reset(seat, seed=int(rng.integers(2**63)) if seed is not None else None)

    def act(self, observation: np.ndarray) -> np.ndarray:
        return self.current.act(observation)

    def step_info(self) -> StepInfo:
        return self.current.step_info()

    def describe(self) -> PartnerDescription:
        return {"kind": "personas", "name": self.current.name, "params": {"drawn_from": [p.name for p in self.people]}}
