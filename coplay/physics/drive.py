"""The tray's axis drive, stated once: a rate command followed by a first-order lag, under a rate and an acceleration
limit.

Each axis turns at a rate ``v`` (rad/s) that follows the rate it is commanded, ``u``, as a first-order lag of time
constant ``response_time`` (``TrayLimits.response_time``): dv/dt = (u - v) / response_time. In simulation it is
a MuJoCo velocity servo (``coplay.physics.mjcf``) that MuJoCo integrates implicitly, step by step. Held at ``u``
for ``duration`` s, the gap ``v - u`` shrinks by a factor ``decay``, and (``lag``)

    v' = u + (v - u) decay,    angle' = angle + u duration + (v - u) response_time (1 - decay),

with decay = exp(-duration / response_time) in continuous time, and (response_time / (response_time + h))^j
after j of MuJoCo's implicit steps of h s (``servo_decay``). Either way the rest point,
``angle + response_time * v`` (``rest_angle``: where the axis comes to rest if commanded to stop), moves by
exactly ``u * duration``, which is what lets the simulated governor (``coplay.physics.limits.safe_rate``) keep
the angle inside its limit at every instant. The lag's initial acceleration is (u - v) / response_time, so the
acceleration limit is a step of at most ``max_accel * response_time`` from the rate (``limit_command``).

The simulated tray (``MujocoTray``, through ``safe_rate``), the lab's governor (``coplay.hardware.governor``) and
fit-sim's replay of the drive (``coplay.analysis.fit_sim.drive``) all take the drive from here.
"""

from __future__ import annotations

from typing import Any, TypeVar

import numpy as np

from coplay.core.config import TrayLimits
from coplay.physics.numbers import FLOATS, Floats, Numbers

__all__ = ["clip", "lag", "limit_command", "rest_angle", "servo_decay"]

# A float, or a numpy array of them: fit-sim samples the lag at many times at once.
Value = TypeVar("Value", float, np.ndarray)


def clip(value: float, low: float, high: float) -> float:
    """``value`` within [low, high] (low <= high), for a float: the governors' hot-path clip."""
    return Floats.clip(value, low, high)


def limit_command(command: Any, rate: Any, limits: TrayLimits, numbers: Numbers = FLOATS) -> Any:
    """The rate command within the drive's acceleration limit from ``rate``, then within its rate limit.

    Args:
        command: The rate asked for (rad/s), finite: a float, or an array of N (with ``numbers=ARRAYS``).
        rate: The rate the step is taken from (rad/s): the drive's own (the simulated governor), or the rate last
            sent to it (the lab's).
        limits: The tray's limits: ``max_rate``, and ``max_accel * response_time``, the largest step from
            ``rate`` whose initial acceleration through the lag is within ``max_accel``.
        numbers: ``FLOATS`` for floats, ``ARRAYS`` for arrays (``coplay.physics.numbers``).

    Returns:
        ``command`` clipped to ``max_accel * response_time`` either side of ``rate``, then to ``+-max_rate``: the
        rate limit wins where the two leave nothing between them (a ``rate`` beyond the rate limit).
    """
    top, step = limits.max_rate, limits.max_accel * limits.response_time
    return numbers.clip(numbers.clip(command, rate - step, rate + step), -top, top)


def rest_angle(angle: float, rate: float, response_time: float) -> float:
    """Where the axis comes to rest if commanded to stop now (rad): ``angle + response_time * rate``.

    Args:
        angle: The axis's angle (rad).
        rate: Its rate (rad/s).
        response_time: The lag's time constant (s).

    Returns:
        The rest point, which a command ``u`` held for ``duration`` s moves by exactly ``u * duration``.
    """
    return angle + response_time * rate


def servo_decay(steps: Value, response_time: float, timestep: float) -> Value:
    """The share of the gap between the rate and a held command that ``steps`` implicit steps leave.

    Args:
        steps: How many of MuJoCo's steps (a float, or an array of them: fractional steps interpolate).
        response_time: The lag's time constant (s).
        timestep: The physics step h (s).

    Returns:
        (response_time / (response_time + h)) ** steps: one implicit step of dv/dt = (u - v) / response_time takes
        v to (response_time v + h u) / (response_time + h).
    """
    return (response_time / (response_time + timestep)) ** steps


def lag(
    angle: Value, rate: Value, command: Value, duration: Value, response_time: float, decay: Value
) -> tuple[Value, Value]:
    """The axis's angle and rate after holding ``command`` for ``duration`` s, through the lag.

    Args:
        angle: The angle at the start (rad).
        rate: The rate at the start (rad/s).
        command: The rate command held (rad/s).
        duration: How long it is held (s).
        response_time: The lag's time constant (s).
        decay: The share of the gap ``rate - command`` left at the end: ``servo_decay(steps, ...)`` for
            MuJoCo's steps, ``exp(-duration / response_time)`` in continuous time.

    Returns:
        (angle, rate) at the end: ``angle + command * duration + (rate - command) * response_time * (1 - decay)``
        and ``command + (rate - command) * decay``. Floats for floats; arrays broadcast.
    """
    gap = rate - command
    return angle + duration * command + gap * response_time * (1.0 - decay), command + gap * decay
