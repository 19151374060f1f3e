"""Adaptive people for N worlds in one array call: ``adaptive:NAME`` in every world, each learning on its own.

Within a trial each world's person is a scripted person (``ScriptedForAll``) with that world's traits and pace.
Between trials, when a world starts its next trial, its person learns from the one it played, as
``AdaptiveHuman`` does (``partners.adaptive.Learnt.after_trial``): practice, fatigue and rest, and the estimate
of the partner's axis. So world w plays, bit for bit, what an ``AdaptiveHuman`` reset with world w's seeds plays,
trial after trial (``tests/test_scripted_batch.py``). The fit after a trial stays per world (a loop over the
worlds that end): it runs once a trial, not once a frame.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from coplay.core.config import MazeConfig
from coplay.physics.numbers import ARRAYS
from partners.adaptive import Learning, Learnt
from partners.scripted import Persona
from partners.scripted_batch import ScriptedForAll
from partners.waypoint import AXIS, wanted_velocity


class AdaptiveForAll(ScriptedForAll):
    """One adaptive persona in one seat of N worlds (a ``BatchedPartner``): ``AdaptiveHuman`` in each.

    Args:
        initial: the persona as it starts, before any practice.
        learning: how it learns (its ``[NAME.practice]``, ``[NAME.fatigue]``, ``[NAME.adaptation]`` tables).
        n: how many worlds.
        config: the maze (default ``MazeConfig()``).
        learnt: what every world's person has learnt at the start (default nothing yet: ``Learnt.fresh``).
    """

    def __init__(
        self,
        initial: Persona,
        learning: Learning,
        n: int,
        config: MazeConfig | None = None,
        *,
        learnt: Learnt | None = None,
    ) -> None:
        practice = learning.practice
        # Practice moves the reaction delay between the persona's and its practised one, never beyond.
        longest = max(initial.reaction_delay, practice.reaction_delay) if practice else initial.reaction_delay
        super().__init__(initial, n, config, longest_delay=longest)
        self.initial, self.learning = initial, learning
        start = Learnt.fresh(learning) if learnt is None else learnt
        self.learnt = [start] * n  # world w's person's learnt state
        self._play(range(n), start.traits(initial, learning), start.pace(learning))
        # Per world and frame of the trial: the partner-axis velocity the person's strategy wanted, and the one seen.
        self._wanted = np.zeros((n, self.config.max_frames))
        self._moved = np.zeros((n, self.config.max_frames))

    def learnt_states(self) -> list[dict[str, float | int]]:
        """What each world's person has learnt (``AdaptiveHuman.learnt_state`` of each)."""
        return [learnt.as_dict() for learnt in self.learnt]

    def reset(self, seat: str, worlds: Sequence[int], seeds: Sequence[int | None]) -> None:
        """The given worlds start a trial; a world that played one first learns from it (as ``AdaptiveHuman``)."""
        for i in worlds:
            frames = int(self._frames[i])
            if frames:
                learnt = self.learnt[i].after_trial(
                    self.learning, self._wanted[i, :frames], self._moved[i, :frames], self.config.frame_duration
                )
                self.learnt[i] = learnt
                self._play([i], learnt.traits(self.initial, self.learning), learnt.pace(self.learning))
        super().reset(seat, worlds, seeds)

    def _saw(self, perceived: np.ndarray) -> None:
        """Each world's person notes what its strategy wanted of the partner's axis this frame, and what it saw."""
        if self.learning.adaptation is None:
            return
        frame = self._frames - 1
        if int(frame.max()) >= self._wanted.shape[1]:  # a trial longer than the maze's (another config's env)
            self._wanted, self._moved = (np.pad(a, ((0, 0), (0, a.shape[1]))) for a in (self._wanted, self._moved))
        partner = AXIS["tilt_y" if self.seat == "tilt_x" else "tilt_x"].coord
        rows = np.arange(self.n)
        self._wanted[rows, frame] = wanted_velocity(perceived, self.config, self.gains, self._aim, ARRAYS)[partner]
        self._moved[rows, frame] = perceived[:, 2 + partner]
