"""An exact lab for the governor's tests: a tray with no stops of its own, its drive a lag or a ramp, in virtual time.

``KinematicTray`` integrates each axis in closed form, so ``worst`` is the largest angle the tray ever reached,
to rounding, not a sample of it: the lag (``Lag``: the rate a first-order lag of the command) or the ramp
(``Ramp``: the rate moves to the command at a fixed acceleration, as UR's ``speedL`` and ``speedStop`` do). A
command takes effect ``delay`` s after it is sent. ``StampedMocap`` serves coplay's own ``BodyPose`` for the
tray, a ball resting on it and two handheld trays, from frames the cameras took every 10 ms and that arrive
``latency`` s later, with Motive's frame time advancing, stalled or running back. ``LoggingRobot`` records every
command it is given. Nothing here is MuJoCo, and nothing is shared with ``sim_lab``.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from coplay.hardware.mocap import BodyPose
from coplay.hardware.real_tray import RealTray
from coplay.physics.tray import tray_rotation
from tests.standins.sim_lab import BALL, HANDHELD_X, HANDHELD_Y, TRAY, identity_calibration

FRAME_PERIOD_MS = 10  # Motive at 100 Hz
MOTIVE_EPOCH = 100.0  # s: Motive's frame time at the first frame (not 0, which natnet's users read as "none")
CLOCKS = ("advancing", "stalled", "backward")


@dataclass(frozen=True)
class Lag:
    """A first-order lag: the rate approaches the command as exp(-t / response_time)."""

    response_time: float = 0.05

    def step(self, rate: float, command: float, t: float) -> tuple[float, float]:
        """The rate after ``t`` s, and the angle turned meanwhile."""
        decay = math.exp(-t / self.response_time)
        return command + (rate - command) * decay, command * t + (rate - command) * self.response_time * (1 - decay)

    def zero_crossing(self, rate: float, command: float) -> float | None:
        return self.response_time * math.log(1 - rate / command) if rate * command < 0 else None


@dataclass(frozen=True)
class Ramp:
    """A ramp: the rate moves to the command at ``accel`` rad/s^2 and stays there."""

    accel: float = 20.0

    def step(self, rate: float, command: float, t: float) -> tuple[float, float]:
        reach = abs(command - rate) / self.accel
        side = 1.0 if command > rate else -1.0
        s = min(t, reach)
        return (command if t >= reach else rate + side * self.accel * t), (
            rate * s + side * self.accel * s * s / 2 + command * (t - s)
        )

    def zero_crossing(self, rate: float, command: float) -> float | None:
        return abs(rate) / self.accel if rate * command < 0 else None


@dataclass
class KinematicTray:
    """Two axes, unclamped, in virtual milliseconds; ``frames`` keeps the angles at every camera frame."""

    drive: Lag | Ramp
    delay: float = 0.0  # s from a command sent to its effect
    angles: list[float] = field(default_factory=lambda: [0.0, 0.0])
    rates: list[float] = field(default_factory=lambda: [0.0, 0.0])
    t: float = 0.0
    worst: float = 0.0  # the largest |angle| ever, exactly
    frames: dict[int, tuple[float, float]] = field(default_factory=dict)
    _commands: tuple[float, float] = (0.0, 0.0)
    _pending: list[tuple[float, tuple[float, float]]] = field(default_factory=list)

    def __post_init__(self) -> None:
        for frame in range(-100, 1):  # the tray at rest for a second before the test begins
            self.frames[frame] = (self.angles[0], self.angles[1])

    def command(self, rates: tuple[float, float]) -> None:
        self._pending.append((self.t + self.delay, (float(rates[0]), float(rates[1]))))

    def advance(self, dt: float) -> None:
        end = self.t + dt
        while True:
            self._take_effect()
            at = self.t * 1000 / FRAME_PERIOD_MS
            frame = round(at)
            if abs(at - frame) < 1e-6:  # at a camera frame (to rounding): the cameras see the tray now
                self.frames.setdefault(frame, (self.angles[0], self.angles[1]))
                frame += 1
            else:
                frame = math.ceil(at)
            if self.t >= end - 1e-12:
                self._hold(max(end - self.t, 0.0))
                self.t = max(self.t, end)  # a sleep of less than the rounding still moves the clock
                return
            until = min([end, frame * FRAME_PERIOD_MS / 1000] + [when for when, _ in self._pending if when > self.t])
            self._hold(until - self.t)
            self.t = until

    def _take_effect(self) -> None:
        while self._pending and self._pending[0][0] <= self.t + 1e-12:
            self._commands = self._pending.pop(0)[1]

    def _hold(self, t: float) -> None:
        for axis in range(2):
            rate, command = self.rates[axis], self._commands[axis]
            crossing = self.drive.zero_crossing(rate, command) if command != 0 else None
            if crossing is not None and crossing < t:  # the angle's extreme inside the step
                _, turned = self.drive.step(rate, command, crossing)
                self.worst = max(self.worst, abs(self.angles[axis] + turned))
            self.rates[axis], turned = self.drive.step(rate, command, t)
            self.angles[axis] += turned
            self.worst = max(self.worst, abs(self.angles[axis]))


class VirtualClock:
    def __init__(self, tray: KinematicTray) -> None:
        self.tray = tray

    def now(self) -> float:
        return self.tray.t

    def sleep(self, dt: float) -> None:
        if dt > 0:
            self.tray.advance(dt)


class StampedMocap:
    """The latest frame to have arrived, as ``BodyPose``s: the cameras take frame k at k x 10 ms, it arrives
    ``latency`` s later. ``latency_known``: Motive's clock says how late (``BodyPose.latency``), else only the
    arrival is known and ``assumed_latency`` bounds the delay. From frame ``fault_from`` on, Motive's frame time
    is ``clock``: "advancing" as it should, "stalled" (the last good time again) or "backward" (1 ms a frame)."""

    def __init__(
        self, tray: KinematicTray, *, latency: float = 0.0, latency_known: bool = False, assumed_latency: float = 0.0,
        clock: str = "advancing", fault_from: int = 10**9, ball=(-0.15, 0.15),
    ) -> None:  # fmt: skip
        if clock not in CLOCKS:
            raise ValueError(f"clock is one of {CLOCKS}, got {clock!r}")
        self.tray, self.latency, self.latency_known = tray, latency, latency_known
        self.assumed_latency, self.clock, self.fault_from = assumed_latency, clock, fault_from
        self.ball = np.array([ball[0], ball[1], 0.03])

    def motive_time(self, frame: int) -> float:
        if self.clock == "advancing" or frame < self.fault_from:
            return MOTIVE_EPOCH + frame * FRAME_PERIOD_MS / 1000
        last_good = MOTIVE_EPOCH + (self.fault_from - 1) * FRAME_PERIOD_MS / 1000
        return last_good if self.clock == "stalled" else last_good - 0.001 * (frame - self.fault_from + 1)

    def require(self, body_id: int, now: float | None = None) -> BodyPose:
        now = self.tray.t if now is None else now
        frame = max(k for k in self.tray.frames if k * FRAME_PERIOD_MS / 1000 + self.latency <= now + 1e-12)
        theta, phi = self.tray.frames[frame]
        rotation = tray_rotation(theta, phi)
        held = (np.array([0.5, 0.0, 1.0]), np.eye(3))  # the handheld trays, still on a table
        poses = {
            TRAY: (np.zeros(3), rotation),
            BALL: (rotation @ self.ball, np.eye(3)),
            HANDHELD_X: held,
            HANDHELD_Y: held,
        }
        position, body_rotation = poses[body_id]
        return BodyPose(
            body_id, position, body_rotation, True, frame, frame * FRAME_PERIOD_MS / 1000 + self.latency,
            self.motive_time(frame), latency=self.latency if self.latency_known else None,
            assumed_latency=self.assumed_latency,
        )  # fmt: skip


@dataclass
class _Status:
    stop_reason: str | None = None


class LoggingRobot:
    """``URRobot``'s calls, every one recorded with its time: rates go to the tray, a stop commands rest."""

    def __init__(self, tray: KinematicTray) -> None:
        self.tray = tray
        self.log: list[tuple] = []

    def send_tray_rates(self, theta_rate: float, phi_rate: float, *angles: float) -> bool:
        self.log.append(("speed", self.tray.t, theta_rate, phi_rate))
        self.tray.command((theta_rate, phi_rate))
        return True

    def stop(self) -> bool:
        self.log.append(("stop", self.tray.t))
        self.tray.command((0.0, 0.0))
        return True

    def kick(self) -> bool:
        return True

    def status(self) -> _Status:
        return _Status()

    def pose_within_safety_limits(self) -> bool:
        return True

    def rates_sent(self) -> np.ndarray:
        return np.array([entry[2:] for entry in self.log if entry[0] == "speed"], dtype=float).reshape(-1, 2)


def drive_real_tray(
    commands: Callable[[int], float],
    *,
    drive: Lag | Ramp,
    delay: float = 0.0,
    held_late: Callable[[int], bool] = lambda k: False,
    frames: int = 100,
    **mocap: object,
) -> dict:
    """Drive theta by ``commands(k)`` for ``frames`` frames; the next command comes at ``hold_until`` where
    ``held_late(k)``. The tray's worst angle and the faults raised."""
    tray = KinematicTray(drive, delay=delay)
    clock = VirtualClock(tray)
    robot = LoggingRobot(tray)
    real = RealTray(robot, StampedMocap(tray, **mocap), identity_calibration(), now=clock.now, sleep=clock.sleep)
    faults: Counter[str] = Counter()
    for k in range(frames):
        result = real.apply(commands(k), 0.0)
        if result.fault:
            faults[result.fault] += 1
        if held_late(k):
            clock.sleep(real.hold_until - clock.now())
    sent = robot.rates_sent()
    return {"worst_rad": round(tray.worst, 6), "faults": dict(faults), "sent_finite": bool(np.isfinite(sent).all())}


def issue_24_cases() -> dict[str, dict]:
    rng = np.random.default_rng(24)
    randoms = rng.uniform(-1, 1, 100)
    late = {"latency": 0.15, "latency_known": True, "assumed_latency": 0.15}
    return {
        "constant +1, Motive's time back 1 ms a frame": dict(commands=lambda k: 1.0, clock="backward", fault_from=20),
        "constant +1, Motive's time stalled": dict(commands=lambda k: 1.0, clock="stalled", fault_from=20),
        "random commands, Motive's time back": dict(commands=lambda k: randoms[k], clock="backward", fault_from=20),
        "flip every 3 frames, Motive's time back": dict(
            commands=lambda k: (-1.0) ** (k // 3), clock="backward", fault_from=20
        ),
        "flip every frame, every other held to hold_until, fresh mocap": dict(
            commands=lambda k: (-1.0) ** k, held_late=lambda k: k % 2 == 0
        ),
        "flip every frame, held late, mocap 150 ms late (exposure known)": dict(
            commands=lambda k: (-1.0) ** k, held_late=lambda k: True, **late
        ),
        "flip every 2 frames, every 2nd held late, mocap 150 ms late (exposure known)": dict(
            commands=lambda k: (-1.0) ** (k // 2), held_late=lambda k: k % 2 == 1, **late
        ),
        "flip every frame, held late, mocap 150 ms late (arrival only)": dict(
            commands=lambda k: (-1.0) ** k, held_late=lambda k: True, latency=0.15, assumed_latency=0.15
        ),
    }
