"""Scripted partners for N worlds in one array call: a persona (``scripted:NAME``) or the ``waypoint`` baseline.

Each is the partner of ``partners.scripted`` / ``partners.waypoint`` for every world at once: the same strategy
(``target_tilt``, ``p_law``, with ``numbers=ARRAYS``), the same perception (``between``), aim (``drifted``) and
waiting rule (``moving``), and each world its own random stream, seeded as that world's own partner would be.
So world w plays, bit for bit, what a ``ScriptedHuman`` (or ``WaypointController``) reset with world w's seeds
plays (``tests/test_scripted_batch.py``). The draws stay per world (a loop, at a trial's start for a persona):
one generator per world is what makes a world's stream its own.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from coplay.core.config import MazeConfig
from coplay.env import check_seat
from coplay.physics.numbers import ARRAYS
from partners.scripted import Persona, between, drifted, moving, persona_play
from partners.waypoint import AXIS, WaypointGains, p_law, target_tilt


def _check(observations: np.ndarray, n: int, name: str) -> np.ndarray:
    obs = np.asarray(observations)
    if obs.shape != (n, 8):
        raise ValueError(f"{name}: observations must be of shape ({n}, 8), got {obs.shape}")
    return obs


class ScriptedForAll:
    """One persona in one seat of N worlds (a ``BatchedPartner``): ``ScriptedHuman(persona)`` in each.

    The traits a person plays by are per world (``_play``): an adaptive person's change, world by world, between
    trials (``AdaptiveForAll``).

    Args:
        persona: the persona every world's person is.
        n: how many worlds.
        config: the maze (default ``MazeConfig()``), as ``ScriptedHuman`` takes it.
        longest_delay: s, the longest reaction delay any world's person will have (default the persona's): how
            many frames each world remembers.
    """

    def __init__(
        self, persona: Persona, n: int, config: MazeConfig | None = None, *, longest_delay: float | None = None
    ) -> None:
        self.persona = persona
        self.name = persona.name
        self.n = n
        self.config = config = config or MazeConfig()
        play = persona_play(persona, config)
        self.gain, self.gains, self._decay = play.gain, play.gains, play.decay  # the same in every world
        # Per world: the aim's drift step, the reaction delay (whole frames and the rest), the noises and the pace.
        self._spread, self._blend = np.zeros(n), np.zeros(n)
        self._late = np.zeros(n, dtype=np.int64)
        self._motor_noise, self._target_noise, self._pace = np.zeros(n), np.zeros(n), np.ones(n)
        self._play(range(n), persona)
        self._rngs = [np.random.default_rng() for _ in range(n)]
        self.seat = "tilt_y"
        # Each world's last frames seen (ball x, y, x_dot, y_dot), by frame number modulo their count: at least
        # late + 2 of them, the newest and the one before it as the person perceives them.
        delay = persona.reaction_delay if longest_delay is None else max(longest_delay, persona.reaction_delay)
        self._span = int(delay / config.frame_duration) + 2
        self._seen = np.zeros((n, self._span, 4))
        self._frames = np.zeros(n, dtype=np.int64)  # frames seen in the trial
        self._noise = np.zeros((n, config.max_frames, 3))  # a trial's draws per world, taken from the end
        self._left = np.zeros(n, dtype=np.int64)  # draws left
        self._aim = (np.zeros(n), np.zeros(n))
        self._waiting = np.zeros(n, dtype=bool)

    def _play(self, worlds: Sequence[int], persona: Persona, pace: float = 1.0) -> None:
        """The given worlds' people play by ``persona``'s traits, at ``pace``, from now on."""
        play = persona_play(persona, self.config)
        index = np.asarray(worlds, dtype=np.int64)
        self._spread[index], self._late[index], self._blend[index] = play.spread, play.late, play.blend
        self._motor_noise[index], self._target_noise[index] = persona.motor_noise, persona.target_noise
        self._pace[index] = pace

    def reset(self, seat: str, worlds: Sequence[int], seeds: Sequence[int | None]) -> None:
        """The given worlds start a trial, as ``ScriptedHuman.reset(seat, seed=...)`` in each."""
        self.seat = check_seat(seat)
        for i, seed in zip(worlds, seeds, strict=True):
            if seed is not None:
                self._rngs[i] = np.random.default_rng(seed)
            self._aim[0][i], self._aim[1][i] = (self._target_noise[i] * self._rngs[i].standard_normal(2)).tolist()
        index = np.asarray(worlds, dtype=np.int64)
        self._frames[index] = 0
        self._left[index] = 0
        self._waiting[index] = self.persona.waits_for > 0

    def _perceived(self) -> np.ndarray:
        """Every world's ball (x, y, x_dot, y_dot), (N, 4), as its person perceives it: reaction_delay ago."""
        rows, frames, span, late = np.arange(self.n), self._frames, self._span, self._late
        newer = self._seen[rows, np.maximum(0, frames - 1 - late) % span]
        older = self._seen[rows, np.maximum(0, frames - 2 - late) % span]
        return between(newer, older, self._blend[:, None])

    def act(self, observations: np.ndarray) -> np.ndarray:
        """Every world's action, (N, 1) float32, for its seat's observation (N, 8)."""
        obs = _check(observations, self.n, self.name)
        p, rows = self.persona, np.arange(self.n)
        state = obs.astype(np.float64)  # ScriptedHuman reads the float32s as Python floats
        self._seen[rows, self._frames % self._span] = state[:, :4]
        self._frames += 1
        for i in np.flatnonzero(self._left == 0).tolist():  # a trial's worth of draws at once
            self._noise[i] = self._rngs[i].standard_normal((self.config.max_frames, 3))
            self._left[i] = self.config.max_frames
        self._left -= 1
        tremor, drift_x, drift_y = self._noise[rows, self._left].T
        self._aim = aim = drifted(self._aim, self._decay, self._spread, drift_x, drift_y)
        perceived = self._perceived()
        self._waiting &= ~moving(perceived[:, 2], perceived[:, 3], p.waits_for)
        tilt = target_tilt(
            perceived, self.seat, self.config, self.gains, aim, p.steer, p.anticipation, self._pace, ARRAYS
        )
        intent = np.where(self._waiting, 0.0, tilt) + self._motor_noise * tremor
        self._saw(perceived)
        action = p_law(intent, state[:, AXIS[self.seat].angle], self.gain, ARRAYS)
        return action.astype(np.float32)[:, None]

    def _saw(self, perceived: np.ndarray) -> None:
        """This frame's perceived balls (N, 4), for people who learn from them (``AdaptiveForAll``)."""


class WaypointForAll:
    """The waypoint strategy in one seat of N worlds (a ``BatchedPartner``): ``WaypointController`` in each.

    Args:
        n: how many worlds.
        config: the maze (default ``MazeConfig()``).
        gains: the strategy's gains (default the ``steady`` way).
        noise: the spread of the Gaussian noise on each action (each world draws its own).
        name: the partner's name, as the spec's ``WaypointController`` has it.
    """

    def __init__(
        self,
        n: int,
        config: MazeConfig | None = None,
        gains: WaypointGains | None = None,
        *,
        noise: float = 0.0,
        name: str = "waypoint",
    ) -> None:
        self.n, self.name = n, name
        self.config = config or MazeConfig()
        self.gains = gains or WaypointGains()
        self.noise = noise
        self.seat = "tilt_y"
        self._rngs = [np.random.default_rng() for _ in range(n)]

    def reset(self, seat: str, worlds: Sequence[int], seeds: Sequence[int | None]) -> None:
        """The given worlds start a trial, as ``WaypointController.reset(seat, seed=...)`` in each."""
        self.seat = check_seat(seat)
        for i, seed in zip(worlds, seeds, strict=True):
            if seed is not None:
                self._rngs[i] = np.random.default_rng(seed)

    def act(self, observations: np.ndarray) -> np.ndarray:
        """Every world's action, (N, 1) float32, for its seat's observation (N, 8)."""
        state = _check(observations, self.n, self.name).astype(np.float64)
        target = target_tilt(state, self.seat, self.config, self.gains, numbers=ARRAYS)
        action = p_law(target, state[:, AXIS[self.seat].angle], self.config.human_gain, ARRAYS)
        if self.noise:
            action = action + self.noise * np.array([rng.standard_normal() for rng in self._rngs])
        return np.clip(action, -1.0, 1.0).astype(np.float32)[:, None]
