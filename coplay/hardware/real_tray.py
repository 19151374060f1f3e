"""``RealTray``: the ``Tray`` backend of the lab, a UR10 holding the tray and OptiTrack watching it.

``MazeEnv(backend=RealTray(robot, mocap, calibration))`` is the same game with
the same rules code as in simulation. Per control frame the tray:

1. reads the state from mocap: ball x, y in the tray frame, the tray's two
   angles, and their velocities by low-pass-filtered finite differences;
2. cuts the two rate commands with the lab's governor
   (``coplay.hardware.governor``: the rate and acceleration limits of the
   simulated tray's, and an angle limit kept for every drive between the
   simulation's lag and UR's speedL ramp), whatever a partner or agent asked for;
3. sends them, and until the frame's deadline watches tracking at mocap rate
   and feeds the robot's watchdog.

Finite or stop: whatever goes wrong stops the robot at once and ends the
trial with a truncation reason, recorded as a safety event:

- ``tracking_lost``: a watched body invalid, or its latest frame older than the
  mocap's ``max_age``; ``mocap_failed``: the mocap's receiver died;
- ``bad_measurement``: a pose that is not finite, a jump no ball or tray can
  make (``MAX_BALL_SPEED``, ``MAX_TILT_RATE``), or a frame whose Motive time
  does not come after the last one's (a stalled or backward clock);
- ``bad_command``: a rate command that is not finite (the robot refuses one
  past the limits itself);
- ``limit_exceeded``: the tray measured past its angle or rate limits, or
  turned about its normal (yaw) by more than ``yaw_limit``;
- ``protective_stop``, ``emergency_stop``: the robot's own, never cleared here;
  ``robot_refused``: the controller refused a command (its program is not
  running: a watchdog trip); ``robot_lost``: the connection to it is gone.

``reset`` rolls the ball to the start by tilting the tray to +-0.1 rad
combinations towards it, as the authors did, waits until it has settled, and
levels the tray.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from coplay.clock.frame_clock import FrameClock
from coplay.clock.safety import safety_event
from coplay.clock.timing import DEFAULT_TIMING, LabTiming
from coplay.core.config import MazeConfig
from coplay.core.errors import CoplayError
from coplay.hardware.calibration import Calibration, tray_angles
from coplay.hardware.governor import Governor
from coplay.hardware.mocap import BadMeasurement, MocapFailed, TrackingLost
from coplay.hardware.robot import BadCommand, RobotLost, RobotStopped
from coplay.physics.tray import PHI, PHI_DOT, THETA, THETA_DOT, X_DOT, Y_DOT, FrameResult, X, Y, captured

# Faster than this, a measured ball or tray did not move: the measurement is wrong (a swapped marker, a glitch). A
# ball on a tray tilted 0.1 rad reaches about 1 m/s; the drive turns at most 1 rad/s.
MAX_BALL_SPEED = 5.0  # m/s
MAX_TILT_RATE = 5.0  # rad/s
# The state's entries the estimator measures (x, y, theta, phi) and those it differentiates them into, in that order.
MEASURED, RATES = [X, Y, THETA, PHI], [X_DOT, Y_DOT, THETA_DOT, PHI_DOT]
ANGLES = (THETA, PHI)  # the two axes' angles, theta's first
BALL, BALL_VELOCITY = slice(X, Y + 1), slice(X_DOT, Y_DOT + 1)  # the ball's (x, y) and (x_dot, y_dot)


class Pose(Protocol):
    """What the tray reads of a body, with times on the monotonic clock (s): ``received`` when it arrived,
    ``exposure`` when the cameras took it if Motive's clock says so (else None), and ``taken`` the earliest and
    the latest time the cameras can have taken it (the governor allows for all of it). ``mocap_timestamp`` is
    Motive's own frame time (s), the estimator's clock. All read-only (``BodyPose`` is frozen)."""

    @property
    def position(self) -> Any: ...

    @property
    def rotation(self) -> Any: ...

    @property
    def received(self) -> float: ...

    @property
    def frame_number(self) -> int: ...

    @property
    def mocap_timestamp(self) -> float: ...

    @property
    def exposure(self) -> float | None: ...

    @property
    def taken(self) -> tuple[float, float]: ...


class Mocap(Protocol):
    def require(self, body_id: int, now: float | None = None) -> Pose: ...


class Robot(Protocol):
    def send_tray_rates(self, theta_rate: float, phi_rate: float, theta: float, phi: float) -> bool: ...
    def kick(self) -> Any: ...
    def stop(self) -> Any: ...
    def status(self) -> Any: ...
    def pose_within_safety_limits(self) -> bool: ...


class TrayFault(CoplayError, RuntimeError):
    """The real tray could not do what was asked (a reset that did not settle, a stop, tracking lost)."""


class StateEstimator:
    """Ball position and tray angles from mocap poses, and their velocities by filtered finite differences."""

    def __init__(self, calibration: Calibration, filter_time: float = DEFAULT_TIMING.filter_time) -> None:
        self.calibration, self.filter_time = calibration, filter_time  # s, the velocities' low-pass time constant
        self.state = np.zeros(8)
        self.yaw = 0.0  # the tray's turn about its normal from level (rad): the hinges allow none
        self.source: Pose | None = None  # the tray's pose the state was last measured from
        self._last: Stamp | None = None  # that pose's frame number and times

    def reset(self) -> None:
        self._last = self.source = None
        self.state[[X_DOT, Y_DOT]] = self.state[[THETA_DOT, PHI_DOT]] = 0.0

    def update(self, tray: Pose, ball: Pose) -> np.ndarray:
        """Fold in the latest poses of the tray body and the ball; the state (8,).

        The same frame again (its number) is nothing new: the state stays, and so does ``source``, the
        pose it came from, whose time the governor uses. Raises ``BadMeasurement``, leaving the state as it was,
        for a pose that is not finite, a jump from the last one that neither the ball nor the tray can make, or a
        frame whose time does not come after the last one's: a Motive clock that stalls or runs back (a restarted
        Motive, a take played back, a clock resynchronised) would otherwise freeze the state while the tray moves.
        One bad sample must not poison the filter.
        """
        stamp = Stamp(tray.frame_number, tray.mocap_timestamp, tray.received)
        dt = 0.0
        if self._last is not None:
            since = stamp.since(self._last)
            if since is None:
                return self.state
            if isinstance(since, str):
                raise BadMeasurement(since)
            dt = since
        for name, pose in (("tray", tray), ("ball", ball)):
            if not (np.all(np.isfinite(pose.position)) and np.all(np.isfinite(pose.rotation))):
                raise BadMeasurement(f"the {name}'s pose is not finite (frame {pose.frame_number})")
        origin, rotation = self.calibration.tray_pose(tray.position, tray.rotation)
        x, y, _ = rotation.T @ (np.asarray(ball.position) - origin)
        relative = self.calibration.level.T @ rotation
        theta, phi = tray_angles(relative)
        values = np.array([x, y, theta, phi])
        if not np.all(np.isfinite(values)):
            raise BadMeasurement(f"the state from frame {tray.frame_number} is not finite: {values.tolist()}")
        previous = self.state[MEASURED].copy()
        if self._last is not None:
            raw = (values - previous) / dt
            if math.hypot(raw[0], raw[1]) > MAX_BALL_SPEED or np.abs(raw[2:]).max() > MAX_TILT_RATE:
                raise BadMeasurement(
                    f"frame {tray.frame_number} jumps from the last: ball {math.hypot(raw[0], raw[1]):.2f} m/s "
                    f"(at most {MAX_BALL_SPEED}), tray {np.abs(raw[2:]).max():.2f} rad/s (at most {MAX_TILT_RATE})"
                )
            # A measurement filter of the differences, not the drive (coplay.physics.drive): a lag of another signal.
            alpha = dt / (self.filter_time + dt)
            rates = self.state[RATES]
            self.state[RATES] = rates + alpha * (raw - rates)
        self.state[MEASURED] = values
        self.yaw = math.atan2(-float(relative[0, 1]), float(relative[0, 0]))  # Rx Ry Rz(yaw): 0 for the hinges
        self._last, self.source = stamp, tray
        return self.state


@dataclass(frozen=True)
class Stamp:
    """When a frame was taken, as the estimator reads it: its number, Motive's frame time (s; 0 where Motive
    gives none, as in its very first frame) and its arrival here (s, monotonic)."""

    number: int
    motive: float
    received: float

    def since(self, last: Stamp) -> float | str | None:
        """Seconds from ``last`` to this frame, by Motive's clock (free of the network's jitter) where both have
        its time, else by their arrival; None for the same frame again (by its number: a mocap may stamp it
        again with a later arrival); a reason, for a frame that cannot be a newer measurement."""
        if self.number == last.number:
            return None
        if self.number < last.number:
            return f"frame {self.number} is older than frame {last.number}, already used"
        motive = bool(self.motive and last.motive)
        dt = self.motive - last.motive if motive else self.received - last.received
        if math.isfinite(dt) and dt > 0:
            return dt
        clock = "Motive's frame time" if motive else "the arrival time"
        how = "is not finite" if not math.isfinite(dt) else "stood still" if dt == 0 else f"ran back {-1e3 * dt:.3f} ms"
        return f"{clock} {how} from frame {last.number} to frame {self.number}: the frame is not a newer measurement"


class RealTray:
    """The lab's tray. ``robot`` is a ``URRobot``, ``mocap`` an ``OptiTrackMocap`` (or stand-ins with their calls).

    It watches the tray, the ball and the handheld trays of ``human_seats`` (default: every calibrated one):
    losing any of them ends the trial. ``timing`` (``LabTiming``) gives its waits and deadlines: ``command_delay``
    (from sending a command to the drive acting on it), ``command_gap`` (the most a command may outlast its frame:
    the watchdog's period), the reset's ``reset_period``, ``reset_timeout`` and ``settle_time``, and the frame
    clock's ``frame_poll``.
    """

    def __init__(
        self,
        robot: Robot,
        mocap: Mocap,
        calibration: Calibration,
        *,
        config: MazeConfig | None = None,
        clock: FrameClock | None = None,
        settle_speed: float = 0.01,
        angle_margin: float = 0.01,
        yaw_limit: float = 0.05,
        human_seats: Sequence[str] | None = None,
        now: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        timing: LabTiming = DEFAULT_TIMING,
    ) -> None:
        self.robot, self.mocap, self.calibration = robot, mocap, calibration
        base = config or MazeConfig()
        ramp = getattr(robot, "acceleration", None)  # URRobot's speedL ramp; a stand-in may have none
        if ramp is not None and ramp != base.limits.max_accel:
            raise ValueError(
                f"the robot ramps at {ramp} rad/s^2 but the governor bounds a ramp of {base.limits.max_accel} "
                "(TrayLimits.max_accel): give URRobot the limits' acceleration"
            )
        if calibration.goal_position is not None:
            from dataclasses import replace

            goal_x, goal_y = calibration.goal_position
            base = replace(base, goal_position=(goal_x, goal_y))  # the measured goal
        self.config = base
        self.timing = timing
        self.clock = clock or FrameClock(
            period=base.frame_duration, poll_interval=timing.frame_poll, clock=now, sleep=sleep
        )
        self.estimator = StateEstimator(calibration, timing.filter_time)
        self.settle_speed = settle_speed  # m/s: slower than this, the ball counts as still
        self.angle_margin = angle_margin  # measured past the limit by this much, the tray is stopped (rad)
        self.yaw_limit = yaw_limit  # turned about its normal by this much (a slipping mount), the tray is stopped
        self._now, self._sleep = now, sleep
        # Every command sent, for the angle limit: the governor bounds every drive between a lag and a ramp.
        self.governor = Governor(base.limits, timing.command_delay, timing.history_horizon)
        self.latencies: list[float] = []  # per frame: mocap exposure (or arrival) to command sent, s
        seats = calibration.handheld_bodies if human_seats is None else human_seats
        self._watched = [calibration.tray_body, calibration.ball_body,
                         *(calibration.handheld_bodies[seat] for seat in seats)]  # fmt: skip

    # -- reading --------------------------------------------------------------------------------
    def _read(self) -> tuple[np.ndarray, Pose]:
        """The state from the latest poses, and the tray's pose it was measured from; TrackingLost (or its kinds)
        if a watched body is lost, stale or wrong. Stale whatever the mocap says: the pose the state came from
        arrived more than the mocap's ``max_age`` ago (the same frame served again and again)."""
        now = self._now()
        poses = {body: self.mocap.require(body, now) for body in self._watched}
        state = self.estimator.update(poses[self.calibration.tray_body], poses[self.calibration.ball_body]).copy()
        source = self.estimator.source
        assert source is not None  # update() succeeded
        if now - source.received > self.timing.max_age:
            raise TrackingLost(
                f"no new mocap frame since frame {source.frame_number}, {now - source.received:.3g} s ago "
                f"(limit {self.timing.max_age:.3g} s)", self.calibration.tray_body
            )  # fmt: skip
        return state, source

    def state(self) -> np.ndarray:
        return self._read()[0]

    @property
    def moving(self) -> bool:
        """Whether the last command sent was a motion (not a stop)."""
        return self.governor.last != (0.0, 0.0)

    @property
    def hold_until(self) -> float:
        """The latest time the command of the last frame may still be carried out: the governor cut it for its
        frame plus ``timing.command_gap``, so past this the tray must be stopped (``RealtimeTray``'s loop does)."""
        return (self.clock.deadline or -math.inf) + self.timing.command_gap

    def check_between_frames(self) -> tuple[str, str] | None:
        """While the last command still moves the tray and no frame runs: (kind, detail) of a reason to stop it
        now (tracking lost, a bad measurement, the tray past its limits), or None."""
        try:
            state, _ = self._read()
        except TrackingLost as lost:
            return lost.kind, str(lost.reason)
        beyond = self._beyond_limits(state)
        return None if beyond is None else ("limit_exceeded", beyond)

    def _stop_reason(self) -> str | None:
        return self.robot.status().stop_reason

    # -- one frame ------------------------------------------------------------------------------
    def apply(self, theta_rate: float, phi_rate: float) -> FrameResult:
        self.clock.begin()
        events: list[dict] = []
        try:
            return self._frame((theta_rate, phi_rate), events)
        except RobotLost as lost:
            return self._fault("robot_lost", str(lost), events)

    def _frame(self, commands: tuple[float, float], events: list[dict]) -> FrameResult:
        period = self.clock.period
        try:
            values = (float(commands[0]), float(commands[1]))
        except (TypeError, ValueError):
            values = (math.nan, math.nan)
        if not (math.isfinite(values[0]) and math.isfinite(values[1])):
            return self._fault("bad_command", f"the rate commands {commands!r} are not finite numbers", events)
        commands = values
        try:
            s, tray_pose = self._read()
        except TrackingLost as lost:
            return self._fault(lost.kind, str(lost.reason), events)
        reason = self._stop_reason()
        if reason is not None:
            return self._fault(reason, f"the robot reports a {reason.replace('_', ' ')}", events)
        beyond = self._beyond_limits(s)
        if beyond:
            return self._fault("limit_exceeded", beyond, events)
        try:
            rates, sent = self._send(commands, s, period, tray_pose.taken)
        except RobotStopped as stop:
            return self._fault(stop.reason, f"the robot refused the command: {stop.reason.replace('_', ' ')}", events)
        except BadCommand as bad:
            return self._fault("bad_command", str(bad), events)
        limited = (bool(rates[0] != commands[0]), bool(rates[1] != commands[1]))
        if not sent:
            reason = self._stop_reason() or "robot_refused"
            return self._fault(reason, "the robot refused the command", events)
        # Recorded as measured: from the exposure when Motive's clock gives it, else from the arrival.
        latency = self._now() - (tray_pose.exposure or tray_pose.received)
        self.latencies.append(latency)
        outcome: dict[str, Any] = {}

        def watch() -> bool:
            try:
                state, _ = self._read()
            except TrackingLost as lost:
                outcome["fault"] = (lost.kind, str(lost.reason))
                return True
            beyond = self._beyond_limits(state)
            if beyond:  # a prediction that was wrong (a drive slower than the limits say): stop it now
                outcome["fault"] = ("limit_exceeded", beyond)
                return True
            self.robot.kick()  # the controller's watchdog stops the robot if coplay goes quiet
            if captured(self.config, state[X], state[Y], state[X_DOT], state[Y_DOT]):
                outcome["in_goal"] = True
                return True
            return False

        ended_early = self.clock.wait(watch)
        late = 0.0 if ended_early or not self.clock.jitter else self.clock.jitter[-1]
        if "fault" in outcome:
            kind, detail = outcome["fault"]
            return self._fault(kind, detail, events)
        if outcome.get("in_goal"):
            self._stop()
        in_goal, timing = bool(outcome.get("in_goal")), (latency, late)
        return FrameResult(self.estimator.state.copy(), in_goal, rates, limited, None, tuple(events), timing)

    def _beyond_limits(self, s: np.ndarray) -> str | None:
        """Why the measured tray is past its limits (a wrong mount or calibration, a drive that lags), or None."""
        limits = self.config.limits
        for name, angle, rate in (("theta", s[THETA], s[THETA_DOT]), ("phi", s[PHI], s[PHI_DOT])):
            if abs(angle) > limits.max_angle + self.angle_margin:
                return f"{name} = {angle:.4f} rad is past the limit +-{limits.max_angle} (+{self.angle_margin})"
            if abs(rate) > 1.5 * limits.max_rate:
                return f"{name}_dot = {rate:.3f} rad/s is past 1.5 x the rate limit {limits.max_rate}"
        if abs(self.estimator.yaw) > self.yaw_limit:
            yaw = self.estimator.yaw
            return f"the tray turned {yaw:.4f} rad about its normal (limit +-{self.yaw_limit}): check the mount"
        return None

    def _send(
        self, commands: Any, s: np.ndarray, duration: float, taken: tuple[float, float]
    ) -> tuple[tuple[float, float], bool]:
        """Cut ``commands`` with the governor and send them; (the rates sent, whether the robot took them).

        The governor keeps the tray inside its angle limit for every drive between the simulation's lag and
        speedL's ramp (docs/lab-safety.md), from the angles measured at some time within ``taken`` and every
        command sent since, with this one held ``duration`` plus ``command_gap`` (the watchdog's period) and the
        tray then stopped: the latest the real-time process lets it run without a new command.
        """
        now = self._now()
        hold = duration + self.timing.command_gap
        rates = self.governor.cut(commands, (float(s[THETA]), float(s[PHI])), taken, now, hold)
        sent = self.robot.send_tray_rates(rates[0], rates[1], float(s[THETA]), float(s[PHI]))
        self.governor.record(now, rates if sent else (0.0, 0.0))
        return rates, sent

    def _stop(self) -> None:
        """Stop the drive; with the robot's link gone its watchdog does (and the reason is reported elsewhere)."""
        now = self._now()
        try:
            self.robot.stop()
        except RobotLost:
            pass
        self.governor.record(now, (0.0, 0.0))

    def _fault(self, kind: str, detail: str, events: list[dict]) -> FrameResult:
        """Stop the robot first, then say why: the trial ends with ``kind`` as its truncation reason."""
        self._stop()
        events.append(safety_event(kind, detail))
        return FrameResult(self.estimator.state.copy(), False, (0.0, 0.0), (True, True), kind, tuple(events))

    # -- between trials -------------------------------------------------------------------------
    def check_state(self, state: np.ndarray) -> None:
        s = np.asarray(state, dtype=float)
        if s.shape != (8,) or not np.all(np.isfinite(s)):
            raise ValueError(f"a state is 8 finite numbers, got {state!r}")
        if np.any(s[X_DOT:] != 0.0):
            raise ValueError("the real tray starts with the ball at rest and the tray level: velocities and angles 0")
        inner = self.config.half_size - self.config.ball_radius
        if max(abs(s[X]), abs(s[Y])) > inner:
            raise ValueError(f"start ({s[X]:.3f}, {s[Y]:.3f}) is off the tray (|x|, |y| <= {inner:.3f} m)")

    def reset(self, state: np.ndarray) -> np.ndarray:
        """Roll the ball to ``state``'s position by tilting, let it settle, level the tray; the state then.

        The ball is steered by tilts (a PD rule on its position, within +-0.1 rad) past waypoints that keep
        it clear of the diagonal walls: from below them to the opening, through it, to the start; then the
        tray is tilted to +-0.1 rad into the start's corner, as the authors did, until the ball is still,
        and levelled. The state returned is the one measured then. Raises ``TrayFault``, with the robot told to
        stop, when it cannot.
        """
        self.check_state(state)
        try:
            return self._roll_to(state)
        except RobotLost as lost:
            raise TrayFault(f"while resetting, {lost}") from None
        except TrackingLost as lost:  # as the tray levelled at the end: it is stopped by then
            self._stop()
            raise TrayFault(f"{lost.kind.replace('_', ' ')} while resetting: {lost.reason}") from None

    def _roll_to(self, state: np.ndarray) -> np.ndarray:
        self.estimator.reset()
        target = np.asarray(state, dtype=float)[BALL]
        began = self._now()
        self._wait_for_tracking(began)  # a body hidden as the reset begins (a hand placing the ball) may come back
        s = self._reset_step((0.0, 0.0))
        route, side = self._route(s[BALL], target), np.sign(s[Y] - s[X])
        while route:
            error = route[0] - s[BALL]
            if np.hypot(*error) < 0.015 and np.hypot(s[X_DOT], s[Y_DOT]) < 0.05:
                route.pop(0)
                continue
            s = self._reset_step(self._steer(error, s[BALL_VELOCITY]), began)
            if np.sign(s[Y] - s[X]) != side:
                # The ball crossed the diagonal, on the route or on its own (still rolling from the tilt the trial
                # ended at): plan again from where it is, or the reset pushes it into the wall for good.
                route, side = self._route(s[BALL], target), np.sign(s[Y] - s[X])
        tilt = self.config.limits.max_angle
        corner = any(np.hypot(*(target - start)) < 1e-3 for start in self.config.starts)
        press = (-math.copysign(tilt, target[1]), math.copysign(tilt, target[0]))  # +phi rolls to +x, +theta to -y
        settled_since = None
        while settled_since is None or self._now() - settled_since < self.timing.settle_time:
            # A start corner lies against walls: tilting into it holds the ball there. Elsewhere the PD rule
            # holds it, and the ball may drift a little while the tray levels.
            s = self._reset_step(press if corner else self._steer(target - s[BALL], s[BALL_VELOCITY]), began)
            near = float(np.hypot(*(s[BALL] - target))) < self.config.ball_radius
            still = np.hypot(s[X_DOT], s[Y_DOT]) < self.settle_speed
            settled_since = (settled_since or self._now()) if near and still else None
        while max(abs(s[THETA]), abs(s[PHI])) > 1e-3 or max(abs(s[THETA_DOT]), abs(s[PHI_DOT])) > 1e-2:
            s = self._reset_step((0.0, 0.0), began)  # level, the ball held in its corner by the walls
        self._stop()
        return self._read()[0]

    def _wait_for_tracking(self, began: float) -> None:
        while True:
            try:
                self._read()
                return
            except MocapFailed as failed:
                raise TrayFault(f"mocap failed: {failed.reason}") from None
            except TrackingLost as lost:
                if self._now() - began > self.timing.reset_timeout:
                    detail = f"tracking did not come back within {self.timing.reset_timeout} s: {lost.reason}"
                    raise TrayFault(detail) from None
            self._pause(self.timing.reset_period)

    def _pause(self, seconds: float) -> None:
        """Wait with the tray stopped, feeding the watchdog every ``timing.pause_kick`` (50 ms): nothing else is sent
        meanwhile."""
        end = self._now() + seconds
        while True:
            self.robot.kick()
            left = end - self._now()
            if left <= 0:
                return
            self._sleep(min(left, self.timing.pause_kick))

    def _route(self, ball: np.ndarray, target: np.ndarray) -> list[np.ndarray]:
        """Waypoints from ``ball`` to ``target`` that no wall blocks: via the opening if the diagonal parts them."""
        if not self.config.walls:
            return [target]
        above = np.sign(ball[1] - ball[0]), np.sign(target[1] - target[0])  # sides of the y = x diagonal
        if above[0] == above[1]:
            return [target]
        near = above[0] * 0.05 * np.array([-1.0, 1.0]) / math.sqrt(2)  # 5 cm off the opening, on the ball's side
        return [near, -near, target]

    def _steer(self, error: np.ndarray, velocity: np.ndarray) -> tuple[float, float]:
        """Tilts (theta, phi) that bring the ball to rest ``error`` away: PD on position, ball accel ~ g sin(tilt)."""
        wanted = 4.0 * error - 3.0 * np.asarray(velocity)  # m/s^2: natural frequency 2/s, damping 0.75
        tilt, g = self.config.limits.max_angle, 0.6 * 9.81
        return float(np.clip(-wanted[1] / g, -tilt, tilt)), float(np.clip(wanted[0] / g, -tilt, tilt))

    def _reset_step(
        self, angles: tuple[float, float], began: float | None = None, rates: tuple[float, float] | None = None
    ) -> np.ndarray:
        """One reset control period towards the given angles (P control through the governor), or at ``rates``."""
        if began is not None and self._now() - began > self.timing.reset_timeout:
            self._stop()
            s = self.estimator.state
            raise TrayFault(
                f"the reset did not finish within {self.timing.reset_timeout} s (ball at ({s[X]:.3f}, {s[Y]:.3f}), "
                f"moving {math.hypot(s[X_DOT], s[Y_DOT]):.3f} m/s, tray at ({s[THETA]:.3f}, {s[PHI]:.3f}) rad, "
                f"asked for ({angles[0]:.3f}, {angles[1]:.3f}))"
            )
        try:
            s, pose = self._read()
        except TrackingLost as lost:
            self._stop()
            raise TrayFault(f"{lost.kind.replace('_', ' ')} while resetting: {lost.reason}") from None
        reason = self._stop_reason()
        if reason is not None:
            raise TrayFault(f"the robot reports a {reason.replace('_', ' ')}: an operator must clear it")
        beyond = self._beyond_limits(s)
        if beyond:
            self._stop()
            raise TrayFault(f"while resetting, {beyond}: check the calibration and the robot's mount")
        try:
            commands = rates if rates is not None else [5.0 * (angles[k] - s[ANGLES[k]]) for k in range(2)]
            _, sent = self._send(commands, s, self.timing.reset_period, pose.taken)
            if not sent:
                self._stop()
                raise TrayFault("the robot refused a reset command (its program is not running: a watchdog trip?)")
        except RobotStopped as stop:
            raise TrayFault(f"the robot reports a {stop.reason.replace('_', ' ')}: an operator must clear it") from None
        except BadCommand as bad:
            self._stop()
            raise TrayFault(f"while resetting, {bad}") from None
        self._sleep(self.timing.reset_period)
        return self.estimator.state.copy()

    def preflight(self, jog_rate: float = 0.05) -> None:
        """Before the first motion of a session: the robot's pose within its safety limits, then a jog of each
        axis, open loop (``jog_rate`` rad/s for ``timing.jog_time`` s, and back), that mocap must see turn the tray that
        way about that axis and no other. A mount whose signs or axes are wrong would make every closed-loop
        motion run away, and the governor's model with it. The tray is levelled afterwards. Raises ``TrayFault``,
        with the robot told to stop, on any mismatch.
        """
        try:
            if not self.robot.pose_within_safety_limits():
                raise TrayFault("pre-flight: the robot's pose is outside its safety limits (isPoseWithinSafetyLimits)")
            self.estimator.reset()
            self._wait_for_tracking(self._now())
            jog_time = self.timing.jog_time
            expected = jog_rate * jog_time
            for axis, name in enumerate(("theta (about the tray's x)", "phi (about the tray's y)")):
                rates = (jog_rate, 0.0) if axis == 0 else (0.0, jog_rate)
                start = self._reset_step((0.0, 0.0), rates=(0.0, 0.0))
                moved = self._jog(rates, jog_time) - start
                self._jog((-rates[0], -rates[1]), jog_time)  # back the same way it came, whatever the wiring
                turned, other = moved[ANGLES[axis]], moved[ANGLES[1 - axis]]
                if not (turned > expected / 2 and abs(other) < expected / 2):
                    self._stop()
                    raise TrayFault(
                        f"pre-flight: a jog of {expected:+.3f} rad in {name} turned the tray {turned:+.4f} rad that "
                        f"way and {other:+.4f} rad about the other axis: the robot mount's signs or axes are wrong"
                    )
            began = self._now()
            while self._now() - began < self.timing.preflight_level_time:  # level again, the signs now known right
                self._reset_step((0.0, 0.0))
            self._stop()
        except RobotLost as lost:
            raise TrayFault(f"pre-flight: {lost}") from None
        except TrackingLost as lost:
            self._stop()
            raise TrayFault(f"pre-flight: {lost.kind.replace('_', ' ')}: {lost.reason}") from None

    def _jog(self, rates: tuple[float, float], seconds: float) -> np.ndarray:
        """Command ``rates`` (rad/s) for ``seconds``, open loop (the governor still cuts them); the state then."""
        self._reset_step((0.0, 0.0), rates=rates)
        began = self._now()
        while self._now() - began < seconds - 1e-9:
            self._reset_step((0.0, 0.0), rates=rates)
        self._stop()
        self._pause(self.timing.jog_rest)  # the drive comes to rest
        return self._read()[0]

    def end_trial(self) -> None:
        """The env's hook when a trial ends: stop the tray where it is (it holds its last rates otherwise)."""
        self._stop()

    def scene(self) -> None:
        """Nothing to draw: the real tray has no MuJoCo model (film it instead)."""
        return None

    def close(self) -> None:
        self._stop()
