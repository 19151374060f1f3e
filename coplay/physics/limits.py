"""The simulation's rate governor: what the simulated tray may command, given its limits.

The real tray's governor (``coplay.hardware.governor``) applies the same rate
and acceleration limits and bounds the angle for every drive between this lag
and the UR's speedL ramp (docs/lab-safety.md). Here the drive is the first-order
lag of ``coplay.physics.drive`` (time constant ``response_time``) from commanded
to actual rate; for that drive ``rest_angle`` (``angle + response_time * rate``)
is exactly the angle the axis comes to rest at if commanded to stop, and it moves
by ``command * duration`` over a segment held at ``command`` (in continuous time
and for MuJoCo's implicit integration alike). Keeping it inside the angle limit
therefore keeps the angle inside the limit at every instant.
"""

from __future__ import annotations

import math
from typing import Any

from coplay.core.config import TrayLimits
from coplay.physics.drive import limit_command, rest_angle
from coplay.physics.numbers import FLOATS, Numbers


def safe_rate(
    angle: Any,
    rate: Any,
    command: Any,
    duration: float,
    limits: TrayLimits,
    angle_high: Any = None,
    numbers: Numbers = FLOATS,
) -> Any:
    """The rate command (rad/s) to hold for ``duration`` s instead of ``command``.

    Applied in order: the rate limit, the acceleration limit (the lag's initial
    acceleration is (command - rate) / response_time), then the angle limit,
    which wins if they conflict; a command that would cross the angle limit is
    cut so that the axis comes to rest exactly at it. With ``angle_high`` the
    angle is only known to lie between ``angle`` and ``angle_high`` (a measurement
    of uncertain age): the command is cut for both ends, and an uncertainty too
    wide to keep both inside the limit gives a stop.

    Finite or stop: a non-finite ``command`` is taken as a request to stop (braked within the acceleration
    limit), and a non-finite ``angle`` or ``rate`` (the axis's state is unknown) gives 0, a stop. Every
    comparison with NaN is false, so without these a NaN would pass every clip below.

    One axis's floats, or with ``numbers=ARRAYS`` (``coplay.physics.numbers``) arrays of N axes, element by
    element the same numbers: the simulated tray and the batched trays take their commands from here.
    """
    if not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"safe_rate needs a positive, finite duration (s), got {duration!r}")
    high = angle if angle_high is None else angle_high
    known = numbers.isfinite(angle) & numbers.isfinite(high) & numbers.isfinite(rate)
    command = numbers.where(numbers.isfinite(command), command, 0.0)
    top, tau = limits.max_rate, limits.response_time
    u = limit_command(command, rate, limits, numbers)
    low_bound = (-limits.max_angle - rest_angle(numbers.minimum(angle, high), rate, tau)) / duration
    high_bound = (limits.max_angle - rest_angle(numbers.maximum(angle, high), rate, tau)) / duration
    # A NaN angle or rate makes both bounds NaN, and `known` false: a stop either way.
    within = numbers.clip(numbers.clip(u, low_bound, high_bound), -top, top)
    return numbers.where(known & (low_bound <= high_bound), within, 0.0)
