"""The lab's rate governor: the rates the real tray may send, for any drive between a lag and a ramp.

The simulated tray's servo is a first-order lag, for which ``coplay.physics.limits.safe_rate`` is exact. The UR10 is
driven by ``speedL``, whose rate ramps to the command at a fixed acceleration, and a real controller may be
anything between. ``DriveBand`` is that class of drives: the rate moves towards the command, never past it,
no slower than the lag of ``response_time`` and no faster than the ramp of ``max_accel`` (a speed of approach
between ``gap / response_time`` and ``max_accel``, whichever order they come in). ``Governor`` keeps every drive
of the band inside the angle limit, whatever the measurement's age and the command's delay, by carrying
intervals: the drive's rate lies between the band's fastest and slowest approach to the highest (or lowest)
command that may be in effect, and the angle between the measured one plus what those rates turn it.

The derivation, what it assumes and the worst case it bounds are in docs/lab-safety.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from coplay.core.config import TrayLimits
from coplay.physics.drive import limit_command

__all__ = ["DriveBand", "Governor"]

_BISECTIONS = 32  # halvings of the 2 rad/s range of commands: under 1e-9 rad/s, far below any drive's resolution


@dataclass(frozen=True)
class DriveBand:
    """Every drive whose rate approaches its command no slower than a first-order lag of ``response_time`` (s)
    and no faster than a ramp of ``max_accel`` (rad/s^2), and never overshoots it.

    The speed at which the gap ``g`` to the command closes lies between ``g / response_time`` and ``max_accel``:
    the *fastest* approach closes it at the larger of the two, the *slowest* at the smaller. The lag (MuJoCo's
    servo), ``speedL``'s ramp and ``speedStop``'s braking at ``max_accel`` are all in the band.
    """

    response_time: float
    max_accel: float

    @classmethod
    def of(cls, limits: TrayLimits) -> DriveBand:
        return cls(limits.response_time, limits.max_accel)

    @property
    def knee(self) -> float:
        """The gap (rad/s) at which the lag closes at exactly ``max_accel``: there the two approaches swap."""
        return self.max_accel * self.response_time

    # Not coplay.physics.drive.lag (one drive's path): a bound on the band, whose lag pieces (continuous time, gap
    # form, expm1) meet the ramp at the knee.
    def gap(self, g0: float, t: float, fastest: bool) -> float:
        """The gap to the command ``t`` s after it was ``g0`` (>= 0), by the fastest or the slowest approach."""
        tau, accel, knee = self.response_time, self.max_accel, self.knee
        if fastest:  # exponential while the gap is above the knee, then linear at max_accel to nothing
            t_exp = tau * math.log(g0 / knee) if g0 > knee else 0.0
            if t <= t_exp:
                return g0 * math.exp(-t / tau)
            return max(min(g0, knee) - accel * (t - t_exp), 0.0)
        t_lin = (g0 - knee) / accel if g0 > knee else 0.0  # linear while above the knee, then exponential
        if t <= t_lin:
            return g0 - accel * t
        return min(g0, knee) * math.exp(-(t - t_lin) / tau)

    def gap_integral(self, g0: float, t: float, fastest: bool) -> float:
        """The integral of the gap over ``t`` s from ``g0``: how far the drive falls behind the command meanwhile."""
        tau, accel, knee = self.response_time, self.max_accel, self.knee
        g_knee = min(g0, knee)
        if fastest:
            t_exp = tau * math.log(g0 / knee) if g0 > knee else 0.0
            s = min(t, t_exp)
            s_lin = min(max(t - t_exp, 0.0), g_knee / accel)
            return g0 * tau * -math.expm1(-s / tau) + g_knee * s_lin - accel * s_lin * s_lin / 2
        t_lin = (g0 - knee) / accel if g0 > knee else 0.0
        s = min(t, t_lin)
        s_exp = max(t - t_lin, 0.0)
        return g0 * s - accel * s * s / 2 + g_knee * tau * -math.expm1(-s_exp / tau)

    def time_to_gap(self, g0: float, g: float, fastest: bool) -> float:
        """How long the gap takes from ``g0`` down to ``g`` (0 <= g): inf where the approach never gets there."""
        if g >= g0:
            return 0.0
        tau, accel, knee = self.response_time, self.max_accel, self.knee
        if fastest:
            t_exp = tau * math.log(g0 / knee) if g0 > knee else 0.0
            return tau * math.log(g0 / g) if g >= knee else t_exp + (min(g0, knee) - g) / accel
        if g >= knee:
            return (g0 - g) / accel
        t_lin = (g0 - knee) / accel if g0 > knee else 0.0
        return t_lin + tau * math.log(min(g0, knee) / g) if g > 0 else math.inf

    def follow(self, rate: float, command: float, t: float, fastest: bool) -> tuple[float, float]:
        """The rate ``t`` s on, approaching ``command`` from ``rate``, and the angle it turns meanwhile (rad)."""
        g0 = abs(command - rate)
        if g0 == 0.0:
            return rate, rate * t
        side = 1.0 if command > rate else -1.0
        return command - side * self.gap(g0, t, fastest), command * t - side * self.gap_integral(g0, t, fastest)


@dataclass
class _Envelope:
    """The band's bound on one axis, ``upper`` or lower: its rate, and how far it has turned since a reference."""

    upper: bool
    rate: float
    turned: float = 0.0

    def advance(self, band: DriveBand, command: float, t: float) -> None:
        # The upper bound approaches the highest command in effect as fast as the band allows when it rises and as
        # slowly as it allows when it falls; the lower bound the other way round.
        rising = command > self.rate
        rate, turned = band.follow(self.rate, command, t, fastest=rising == self.upper)
        self.rate, self.turned = rate, self.turned + turned

    def crossing(self, band: DriveBand, command: float, t: float) -> float | None:
        """When, within the next ``t`` s, the rate passes through zero on its way to ``command`` (or None)."""
        if not self.rate * command < 0.0:
            return None
        rising = command > self.rate
        when = band.time_to_gap(abs(command - self.rate), abs(command), fastest=rising == self.upper)
        return when if when < t else None


Sent = list[tuple[float, tuple[float, float]]]  # (when sent, (theta rate, phi rate)), oldest first
Piece = tuple[float, float, float, float]  # (begin, end, lowest, highest command that may be in effect)
Layout = tuple[float, float, int, int]  # (begin, end, first, last): the commands that may be in effect, by index


class Governor:
    """What the real tray may send: rates that keep every drive of ``DriveBand`` inside the angle limit.

    ``record(when, rates)`` is told of every command sent, stops included; each takes effect somewhere between
    its sending and ``command_delay`` s later. ``cut`` answers the rates to send now, given the angles measured
    at some time within ``taken`` and how long the command may be held (its frame plus the watchdog's period,
    after which the tray is stopped).
    """

    def __init__(self, limits: TrayLimits, command_delay: float, horizon: float) -> None:
        self.limits, self.band = limits, DriveBand.of(limits)
        self.command_delay, self.horizon = command_delay, horizon
        # Sent at -inf: the drive at rest for ever before the others. Once commands are forgotten (``record``), the
        # oldest kept has its own time, and before it nothing is known.
        self._sent: Sent = [(-math.inf, (0.0, 0.0))]

    @property
    def last(self) -> tuple[float, float]:
        """The rates last sent."""
        return self._sent[-1][1]

    def record(self, when: float, rates: tuple[float, float]) -> None:
        """A command sent at ``when``. Those replaced more than ``horizon`` ago are forgotten; what the drive did
        before the oldest one kept is then unknown, and the bounds start from any rate within the rate limit
        once that command has surely taken effect."""
        self._sent.append((when, (float(rates[0]), float(rates[1]))))
        while len(self._sent) > 1 and self._sent[1][0] < when - self.horizon:
            del self._sent[0]

    def cut(
        self, commands: Sequence[float], angles: Sequence[float], taken: tuple[float, float], now: float, hold: float
    ) -> tuple[float, float]:
        """The rates (rad/s) to send at ``now`` instead of ``commands``: within the rate limit, within the
        acceleration limit of the rates last sent, and keeping every drive of the band inside the angle limit
        from now on, if the command is held ``hold`` s and the tray then stopped. ``angles`` were measured at some
        time within ``taken`` (earliest, latest). The angle limit wins over the acceleration limit. Where no
        command keeps it (the bound is past it already, or the last command may still take it past), no command
        may take the bound further than the command farthest from the limit does; where the two limits leave no
        command between them, the answer is a stop.

        Finite or stop: a command that is not finite is taken as a stop; angles or times that are not finite, or
        a measurement interval that runs backwards, give a stop.
        """
        if not (math.isfinite(now) and math.isfinite(hold) and hold > 0):
            raise ValueError(f"Governor.cut needs a finite time and a positive, finite hold, got {now!r}, {hold!r}")
        if not all(math.isfinite(float(v)) for v in (*angles, *taken)) or taken[0] > taken[1]:
            return 0.0, 0.0
        earliest, latest = min(taken[0], now), min(taken[1], now)
        if earliest < now - self.horizon:  # older than the commands kept: what the drive did since is not known
            return 0.0, 0.0
        forgotten = self._sent[0][0] != -math.inf
        # The walk starts where the drive's rate is known: before the first change (nothing forgotten), or from any
        # rate once the oldest command kept has surely taken effect.
        start = self._sent[0][0] + self.command_delay if forgotten else min(earliest, self._first_change())
        if earliest < start:
            return 0.0, 0.0
        # When each command may be in effect is the same for both axes, and does not depend on the command sent
        # now: laid out once. From now on only the commands still taking effect matter, the one sent now, and
        # the stop ``hold`` later.
        past = self._layout([s for s, _ in self._sent], start, now)
        pending = self._sent[self._settled(now) :]
        future = self._layout([*(s for s, _ in pending), now, now + hold], now, now + hold + self.command_delay)
        top = self.limits.max_rate
        rates = []
        for axis in range(2):
            command = float(commands[axis])
            command = command if math.isfinite(command) else 0.0
            wanted = limit_command(command, self.last[axis], self.limits)
            highest, lowest = (top, -top) if forgotten else (self._sent[0][1][axis],) * 2
            pieces, angle = _fill(past, self._sent, axis), float(angles[axis])
            upper = self._carry(pieces, highest, angle, earliest, latest, now, upper=True)
            lower = self._carry(pieces, lowest, angle, earliest, latest, now, upper=False)
            ahead = [*pending, (now, _with(self.last, axis, 0.0)), (now + hold, (0.0, 0.0))]
            low, high = self._allowed(axis, upper, lower, future, ahead)
            rates.append(0.0 if low > high else min(max(wanted, low), high))
        return rates[0], rates[1]

    # -- the bound -----------------------------------------------------------------------------------------------
    def _allowed(
        self, axis: int, upper: _Envelope, lower: _Envelope, layout: list[Layout], ahead: Sent
    ) -> tuple[float, float]:
        """The lowest and the highest command that keep the axis inside the limit (low > high where none does),
        from the bounds now and the commands ``ahead`` laid out as ``layout``; the one sent now is set to each
        candidate in turn."""
        top, limit = self.limits.max_rate, self.limits.max_angle
        sent_now = len(ahead) - 2

        def future(u: float) -> list[Piece]:
            ahead[sent_now] = (ahead[sent_now][0], _with(self.last, axis, u))
            return _fill(layout, ahead, axis)

        def peak(u: float) -> float:
            return self._extreme(upper, future(u))

        def trough(u: float) -> float:
            return self._extreme(lower, future(u))

        # Where not even the command farthest from the limit keeps it (the bound is past it already, or the last
        # command may still take it past), the limit is what that command reaches: no command may take it further.
        ceiling, floor = max(limit, peak(-top)), min(-limit, trough(top))
        high = _largest(lambda u: peak(u) <= ceiling, -top, top)
        low = _smallest(lambda u: trough(u) >= floor, -top, top)
        if high is None or low is None:  # not for a finite bound: -top keeps the ceiling, top the floor
            return 1.0, -1.0
        return low, high

    def _first_change(self) -> float:
        """When the first command after the first was sent (inf if none was)."""
        return self._sent[1][0] if len(self._sent) > 1 else math.inf

    def _settled(self, t: float) -> int:
        """The index of the newest command surely in effect at ``t``."""
        delay = self.command_delay
        return max(j for j, (s, _) in enumerate(self._sent) if s + delay <= t or j == 0)

    def _carry(
        self,
        past: list[Piece],
        rate: float,
        angle: float,
        earliest: float,
        latest: float,
        now: float,
        *,
        upper: bool,
    ) -> _Envelope:
        """The upper (or lower) bound at ``now``: its rate, and as ``turned`` the angle it allows then.

        ``rate`` is the drive's at the walk's start. The angle now is the measured one plus what the drive turned
        since it was measured. With the measurement's time known only within (earliest, latest), the bound takes
        the time that turns it most (least); the turn from there to now is extreme at the interval's ends or where
        the bound's rate passes through zero.
        """
        band = self.band
        env = _Envelope(upper, rate)
        candidates: list[float] = []  # the bound's turn, from the walk's start, at each possible extreme
        here: _Envelope | None = None
        for begin, end, lowest, highest in past:
            command = highest if upper else lowest
            marks = {end, *(t for t in (earliest, latest) if begin <= t <= end)}
            cross = env.crossing(band, command, end - begin)
            if cross is not None and earliest <= begin + cross <= latest:
                marks.add(begin + cross)
            for t in sorted(marks):
                probe = _Envelope(upper, env.rate, env.turned)
                probe.advance(band, command, t - begin)
                if earliest <= t <= latest:
                    candidates.append(probe.turned)
                if t == end == now:
                    here = probe
            env.advance(band, command, end - begin)
        if here is None:  # no piece: the walk starts at now (measured now, nothing sent for ever)
            here, candidates = env, [env.turned]
        extreme = min(candidates) if upper else max(candidates)
        return _Envelope(upper, here.rate, angle + here.turned - extreme)

    def _extreme(self, bound: _Envelope, future: list[Piece]) -> float:
        """The highest (lowest) rest point the bound reaches from now on, through the ``future`` pieces: the
        command sent now, then the stop. The rest point is the bound's angle plus response_time x its rate towards
        the limit: the farthest any drive of the band still turns when stopped. Within a piece it is monotone, or
        falls and then rises, so its extremes are at the joins; after the stop has taken effect it is constant or
        falls."""
        tau, sign = self.limits.response_time, 1.0 if bound.upper else -1.0
        env = _Envelope(bound.upper, bound.rate, bound.turned)
        # Not coplay.physics.drive.rest_angle: the band's rest point adds only a rate towards the limit (any drive).
        best = sign * env.turned + tau * max(sign * env.rate, 0.0)
        for begin, end, lowest, highest in future:
            env.advance(self.band, highest if bound.upper else lowest, end - begin)
            best = max(best, sign * env.turned + tau * max(sign * env.rate, 0.0))
        return sign * best

    def _layout(self, sent: list[float], start: float, end: float) -> list[Layout]:
        """(begin, end, first, last): from ``start`` to ``end``, the intervals in which the commands sent at the
        times ``sent`` (oldest first), from the ``first``-th to the ``last``-th, may each be the one in effect. A
        command sent at ``s`` takes effect somewhere in [s, s + command_delay] and lasts until the next one does;
        while it may or may not have, either drives the axis."""
        delay = self.command_delay
        times = sorted({start, end, *(t for s in sent for t in (s, s + delay) if start < t < end)})
        layout = []
        for begin, stop in zip(times, times[1:], strict=False):
            newest = max((j for j, s in enumerate(sent) if s <= begin), default=0)
            settled = max((j for j, s in enumerate(sent) if s + delay <= begin), default=0)
            layout.append((begin, stop, min(settled, newest), newest))
        return layout


def _fill(layout: list[Layout], sent: Sent, axis: int) -> list[Piece]:
    """The layout's intervals with the lowest and the highest of the commands that may be in effect in each."""
    pieces = []
    for begin, stop, first, last in layout:
        values = [rates[axis] for _, rates in sent[first : last + 1]]
        pieces.append((begin, stop, min(values), max(values)))
    return pieces


def _with(rates: tuple[float, float], axis: int, value: float) -> tuple[float, float]:
    return (value, rates[1]) if axis == 0 else (rates[0], value)


def _largest(ok: Callable[[float], bool], low: float, high: float) -> float | None:
    """The largest x in [low, high] with ok(x), for ok true up to some point and false past it (None: nowhere)."""
    if ok(high):
        return high
    if not ok(low):
        return None
    for _ in range(_BISECTIONS):
        mid = (low + high) / 2
        low, high = (mid, high) if ok(mid) else (low, mid)
    return low


def _smallest(ok: Callable[[float], bool], low: float, high: float) -> float | None:
    """The smallest x in [low, high] with ok(x), for ok false up to some point and true past it (None: nowhere)."""
    found = _largest(lambda x: ok(-x), -high, -low)
    return None if found is None else -found
