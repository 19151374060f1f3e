"""The maze strategy a scripted seat follows, and a noise-only controller built on it.

A seat moves only its own axis and reads the ball like a person reading the
tray. From where the ball is it wants the ball to move with some velocity: on
the start side, along the diagonal to line up with the opening, then through
it; on the goal side, toward the hole, slowing down as it gets there. This
field depends on the state alone, so two seats following it agree without
talking. A seat tilts its own axis in proportion to the velocity its own
coordinate still lacks, and drives the axis there with the paper's P-law
``a = clip(k_p (target - angle), -1, 1)``.

Steering by velocity error rather than by position error keeps the loop stable
through the reaction delay and the half-second lag of the P-law.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from coplay.core.config import MazeConfig
from coplay.env import check_seat
from coplay.physics.numbers import FLOATS, Numbers
from coplay.physics.tray import PHI, PHI_DOT, THETA, THETA_DOT, X, Y
from coplay.play.partner import PartnerDescription
from partners.base import PartnerBase


class SeatAxis(NamedTuple):
    """Where a seat's numbers are in the state, and which way its tilt rolls the ball."""

    coord: int  # the ball coordinate the seat moves
    angle: int  # the seat's tray angle
    rate: int  # the seat's tray rate
    sign: float  # phi > 0 sends the ball to +x, theta > 0 to -y


AXIS = {"tilt_x": SeatAxis(Y, THETA, THETA_DOT, -1.0), "tilt_y": SeatAxis(X, PHI, PHI_DOT, 1.0)}
SQRT2 = math.sqrt(2)
G_ROLL = 0.6 * 9.81  # m/s^2 of ball acceleration per rad of tilt, near enough for steering


@dataclass(frozen=True)
class WaypointGains:
    """The waypoint strategy's gains: how fast it wants the ball to go, where it lines it up, how hard it corrects.

    The defaults are the ``steady`` way, the scripted expert's; ``STRATEGIES`` holds the other ways to play.

    Args:
        approach: 1/s: the speed it wants per m of distance to the point it aims at.
        max_speed: m/s: the fastest it wants the ball to move.
        pass_speed: m/s: the speed it wants through the opening, once the ball is lined up.
        lined_up: m off the opening's axis that still counts as lined up.
        entry: m before the opening, on its axis, where it lines the ball up.
        response: s: how fast it wants the ball's velocity corrected (a shorter time tilts harder).
        max_tilt: rad: the largest target tilt it asks for.
    """

    approach: float = 0.8  # 1/s: wanted speed per m of distance to the point aimed at
    max_speed: float = 0.25  # m/s: the fastest it wants the ball to move
    pass_speed: float = 0.3  # m/s: through the opening, once lined up
    lined_up: float = 0.015  # m off the opening's axis that counts as lined up
    entry: float = 0.06  # m before the opening, on its axis, where it lines up
    response: float = 0.5  # s: how fast it wants the ball's velocity corrected
    max_tilt: float = 0.1  # rad, the largest target tilt it asks for


# Ways to play the same maze, as gains of the one strategy: how fast a person lets the ball go, how
# far before the opening they line it up, how hard they correct. A partner expecting another way
# plays worse with them: these are conventions as much as skills.
STRATEGIES: dict[str, WaypointGains] = {
    "steady": WaypointGains(),  # the default: the scripted expert's way
    # Keeps the ball slow everywhere and creeps through the opening.
    "cautious": WaypointGains(approach=0.5, max_speed=0.12, pass_speed=0.15, response=0.7),
    # Carries speed: fast approach, fast through the opening, sharp corrections.
    "hasty": WaypointGains(approach=1.4, max_speed=0.45, pass_speed=0.5, response=0.3),
    # Lines the ball up far before the opening, and only counts it as lined up when it is close to the axis.
    "wide": WaypointGains(entry=0.11, lined_up=0.01, pass_speed=0.25),
    # The adaptive personas' ways (partners/adaptive_personas.toml), kept apart from the held-out suite's above:
    # brings the ball almost to a stop at the opening, then eases it through ...
    "stop-first": WaypointGains(approach=0.8, max_speed=0.2, pass_speed=0.08, lined_up=0.03),
    # ... or carries speed through it, correcting briskly.
    "carry": WaypointGains(approach=1.2, max_speed=0.35, pass_speed=0.4, response=0.4),
}


def wanted_velocity(
    observation: Sequence[float] | np.ndarray,
    config: MazeConfig,
    gains: WaypointGains,
    aim: tuple[Any, Any] = (0.0, 0.0),
    numbers: Numbers = FLOATS,
) -> tuple[Any, Any]:
    """The ball velocity (m/s, tray frame) the strategy wants where the ball is; ``aim`` shifts its targets (m).

    One observation (floats), or with ``numbers=ARRAYS`` (``coplay.physics.numbers``) N of them, (N, 8) or
    (N, 4) rows, and (N,) arrays back: the same numbers, world by world.
    """
    x, y = numbers.column(observation, X) - aim[0], numbers.column(observation, Y) - aim[1]
    # The start side of the diagonal (y > x) works in the opening's frame.
    along = (x + y) / SQRT2  # along the diagonal, 0 on the opening's axis
    across = (x - y) / SQRT2  # across it, negative on the start side
    lined_up = numbers.where(abs(across) < gains.entry * 1.5, numbers.maximum(1.0 - abs(along) / gains.lined_up, 0.0),
                             0.0)  # fmt: skip
    v_along = -gains.approach * along
    v_across = lined_up * gains.pass_speed + (1.0 - lined_up) * gains.approach * (-gains.entry - across)
    # The goal side: straight for the hole.
    gx, gy = config.goal_position
    start_side = y - x > 0
    vx = numbers.where(start_side, (v_along + v_across) / SQRT2, gains.approach * (gx - x))
    vy = numbers.where(start_side, (v_along - v_across) / SQRT2, gains.approach * (gy - y))
    speed = numbers.sqrt(vx * vx + vy * vy)
    fast = speed > gains.max_speed
    over = numbers.where(fast, speed, 1.0)  # no division by a speed of 0 on the branch not taken
    return numbers.where(fast, vx * gains.max_speed / over, vx), numbers.where(fast, vy * gains.max_speed / over, vy)


def target_tilt(
    observation: Sequence[float] | np.ndarray,
    seat: str,
    config: MazeConfig,
    gains: WaypointGains,
    aim_offset: tuple[Any, Any] = (0.0, 0.0),
    steer: Any = 1.0,
    anticipation: Any = 1.0,
    pace: Any = 1.0,
    numbers: Numbers = FLOATS,
) -> Any:
    """The tilt (rad) ``seat`` wants for its own axis (floats, or (N,) arrays with ``numbers=ARRAYS``).

    ``steer`` > 1 oversteers and < 1 understeers; ``anticipation`` < 1 heeds
    less of the ball's own velocity (brakes late); ``pace`` scales the velocity
    the strategy wants on this axis (a person matching a partner slower or
    quicker than the strategy's own pace, so the ball keeps to the planned path).
    """
    coord, _, _, sign = AXIS[seat]
    wanted = pace * wanted_velocity(observation, config, gains, aim_offset, numbers)[coord]
    lacking = wanted - anticipation * numbers.column(observation, 2 + coord)
    tilt = steer * lacking / (G_ROLL * gains.response)
    return sign * numbers.clip(tilt, -gains.max_tilt, gains.max_tilt)


def p_law(target: Any, angle: Any, gain: Any, numbers: Numbers = FLOATS) -> Any:
    """The paper's handheld-tray law: a = clip(k_p (target - angle), -1, 1) (floats, or arrays)."""
    return numbers.clip(gain * (target - angle), -1.0, 1.0)


class WaypointController(PartnerBase):
    """The strategy with no human traits but white noise on the action: a competent baseline seat.

    Args:
        config: the maze it plays (default ``MazeConfig()``): the goal it steers to, and the P-law's gain,
            ``human_gain``.
        gains: the strategy's gains (default ``WaypointGains()``, the ``steady`` way); ``STRATEGIES`` holds others.
        noise: >= 0: the spread (standard deviation) of the Gaussian noise added to each action, in action units
            (the action is then clipped to [-1, 1]); 0 plays the strategy as it is.
        seed: seeds the noise until a ``reset`` gives another seed; None draws fresh entropy.
    """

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
        self.seat = check_seat(seat)
        if seed is not None:
            self._rng = np.random.default_rng(seed)

    def act(self, observation: np.ndarray) -> np.ndarray:
        angle = AXIS[self.seat].angle
        target = target_tilt(observation, self.seat, self.config, self.gains)
        a = p_law(target, float(observation[angle]), self.config.human_gain)
        if self.noise:
            a += self.noise * self._rng.standard_normal()
        return np.array([min(max(a, -1.0), 1.0)], dtype=np.float32)

    def describe(self) -> PartnerDescription:
        return {"kind": "waypoint", "name": self.name, "params": {"noise": self.noise}}
