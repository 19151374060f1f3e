"""A scripted controller for either seat: steer the ball through the opening to the goal.

Each seat moves only its own axis and reads the ball like a person reading the
tray: it picks a waypoint from where the ball is (memoryless, so two such
controllers agree without talking), turns the ball's error along its own axis
into a target tilt with a PD rule, and drives its axis there with the paper's
P-law ``a = clip(k_p (target - angle), -1, 1)``. It is a competent baseline
partner, not a model of a person.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from coplay.config import MazeConfig
from coplay.env import SEATS

# Rolling direction per seat: phi > 0 sends the ball to +x, theta > 0 to -y.
_AXIS = {"tilt_x": (1, 4, 6, -1.0), "tilt_y": (0, 5, 7, 1.0)}  # ball coord, angle, rate, sign


@dataclass
class WaypointGains:
    position: float = 0.7  # rad of target tilt per m of error
    velocity: float = 1.0  # rad per m/s of ball speed
    tray: float = 2.0  # k_p of the P-law
    max_tilt: float = 0.1  # rad, the largest target tilt it asks for
    entry: float = 0.06  # m from the centre, along the opening's normal, where it lines up
    aligned: float = 0.03  # m off the opening's normal that counts as lined up


class WaypointController:
    """Bring the ball to the diagonal's opening, through it, then to the goal."""

    def __init__(
        self,
        config: MazeConfig | None = None,
        gains: WaypointGains | None = None,
        *,
        noise: float = 0.0,
        seed: int | None = None,
    ) -> None:
        self.config = config or MazeConfig()
        self.gains = gains or WaypointGains()
        self.noise = noise
        self.name = "waypoint" if noise == 0 else f"waypoint(noise={noise:g})"
        self._rng = np.random.default_rng(seed)
        self.seat = "tilt_y"

    def reset(self, seat: str, *, seed: int | None = None) -> None:
        if seat not in SEATS:
            raise ValueError(f"unknown seat {seat!r}; the seats are {list(SEATS)}")
        self.seat = seat
        if seed is not None:
            self._rng = np.random.default_rng(seed)

    def waypoint(self, observation: np.ndarray) -> tuple[float, float]:
        """Where the ball should go next (m, tray frame), from where it is."""
        x, y = float(observation[0]), float(observation[1])
        g = self.gains
        entry = g.entry / np.sqrt(2)
        if y - x > 0:  # still on the start side of the diagonal
            if abs(x + y) > g.aligned * np.sqrt(2):
                return -entry, entry
            return entry, -entry
        return self.config.goal_position

    def target_angle(self, observation: np.ndarray) -> float:
        """The tilt (rad) this seat wants for its own axis."""
        coord, _, _, sign = _AXIS[self.seat]
        target = self.waypoint(observation)[coord]
        g = self.gains
        error = target - float(observation[coord])
        velocity = float(observation[2 + coord])
        tilt = g.position * error - g.velocity * velocity
        return sign * float(np.clip(tilt, -g.max_tilt, g.max_tilt))

    def act(self, observation: np.ndarray) -> np.ndarray:
        _, angle, _, _ = _AXIS[self.seat]
        a = self.gains.tray * (self.target_angle(observation) - float(observation[angle]))
        if self.noise:
            a += self.noise * self._rng.standard_normal()
        return np.array([np.clip(a, -1.0, 1.0)], dtype=np.float32)

    def observe(self, transition: dict[str, Any]) -> None:
        pass
