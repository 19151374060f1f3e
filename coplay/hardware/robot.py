"""The UR10 that holds the tray, driven through ur_rtde.

The maze's two actions are tilt rates of the tray about its own x (theta) and y (phi) axes. The robot is driven in
TCP speed (``speedL``) so that the tray turns about its centre: ``TrayMount`` is the calibrated geometry that turns
tilt rates into that TCP twist, and ``URRobot`` sends it and reports the robot's state.

Safety is layered on the controller, not on this process: ``connect()`` arms the controller's watchdog, so the robot
stops by itself if coplay stops sending (crash, hang, cable); every exit path sends ``speedStop``; a protective or
emergency stop is never cleared from here (no unlock calls: recovering is the operator's decision). And
``send_tray_rates`` is the last line of defence: it trusts no caller, and refuses (and stops the robot on) a rate or
angle that is not finite or is past the tray's limits, whatever the governor upstream did.
"""

from __future__ import annotations

import contextlib
import math
import socket
import struct
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from coplay.clock.timing import DEFAULT_TIMING, LabTiming
from coplay.core.config import TrayLimits
from coplay.core.errors import CoplayError

DASHBOARD_PORT, SCRIPT_PORT, RTDE_PORT = 29999, 30003, 30004  # fixed on the controller; ur_rtde takes no port
DASHBOARD_GREETING = b"Connected: Universal Robots Dashboard Server"
RTDE_REQUEST_PROTOCOL_VERSION = 86  # 'V'; the controller answers with the same type and one byte: accepted
# How far past the tray's angle limit a measured angle may be for the twist's kinematics to be trusted at all (rad):
# the tray itself stops at a 0.01 rad margin (RealTray.angle_margin); this only catches what slipped through.
ANGLE_SLACK = 0.05


class RobotStopped(CoplayError, RuntimeError):
    """The robot is protective- or emergency-stopped: the run cannot go on until the operator has cleared it."""

    def __init__(self, reason: str):
        super().__init__(f"robot is stopped ({reason}); clear it on the teach pendant, coplay never unlocks it")
        self.reason = reason

    # Rebuilt from its reason when it comes back from the real-time process.
    def __reduce__(self) -> tuple[type[RobotStopped], tuple[str]]:
        return type(self), (self.reason,)


class RobotLost(CoplayError, ConnectionError):
    """The connection to the controller is gone: its watchdog stops the robot; coplay cannot command it any more."""


class RobotUnreachable(CoplayError, ConnectionError):
    """No UR controller answers at the address (off, another network, remote control off), or it refused setup."""


class BadCommand(CoplayError, ValueError):
    """A tray command that is not finite or is past the limits: refused, and the robot told to stop."""


@dataclass(frozen=True, eq=False)  # numpy fields: compare with np.array_equal
class TrayMount:
    """Where the tray sits on the robot, from calibration, at the level (calibrated) pose.

    ``base_from_tray``: 3x3 rotation whose columns are the tray's x, y, z axes in the robot base frame.
    ``center_offset``: the tray centre minus the TCP position, in the base frame (m).
    Both are taken as constant, which holds for the small tilts of the maze.
    """

    base_from_tray: np.ndarray
    center_offset: np.ndarray

    def __post_init__(self) -> None:
        from coplay.hardware.calibration import check_rotation

        R = check_rotation("base_from_tray", self.base_from_tray).copy()  # a copy: it is made read-only below
        c = np.array(self.center_offset, dtype=float)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise ValueError(f"center_offset must be 3 finite numbers (m), got {c.tolist()}")
        R.setflags(write=False)
        c.setflags(write=False)
        object.__setattr__(self, "base_from_tray", R)
        object.__setattr__(self, "center_offset", c)

    @classmethod
    def identity(cls) -> TrayMount:
        """Tray axes = base axes, centre at the TCP."""
        return cls(np.eye(3), np.zeros(3))

    def to_dict(self) -> dict[str, Any]:
        return {"base_from_tray": self.base_from_tray.tolist(), "center_offset": self.center_offset.tolist()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrayMount:
        return cls(np.asarray(d["base_from_tray"], float), np.asarray(d["center_offset"], float))

    def tcp_speed(self, theta_rate: float, phi_rate: float, theta: float = 0.0, phi: float = 0.0) -> np.ndarray:
        """The speedL twist [vx, vy, vz, wx, wy, wz] (base frame) that turns the tray about its centre.

        The tray's orientation is Rx(theta) Ry(phi) from level, as in the simulation: its angular velocity
        in the level tray frame is [theta_rate, phi_rate cos(theta), phi_rate sin(theta)] (phi turns about
        the y axis that theta has tilted; [theta_rate, phi_rate, 0] would yaw the tray a little every
        tilt, and the yaw would add up). A rigid body turning about the centre moves the TCP at
        ``omega x (p_tcp - p_centre)``, the offset turned with the tray.
        """
        from coplay.physics.tray import tray_rotation

        c, s = np.cos(theta), np.sin(theta)
        omega = self.base_from_tray @ np.array([theta_rate, phi_rate * c, phi_rate * s])
        tilt = self.base_from_tray @ tray_rotation(theta, phi) @ self.base_from_tray.T
        return np.concatenate([-np.cross(omega, tilt @ self.center_offset), omega])


@dataclass(frozen=True, eq=False)  # numpy fields: compare with np.array_equal
class RobotStatus:
    """One reading of the controller's state (RTDE, base frame, m, rad, s)."""

    tcp_pose: np.ndarray  # x, y, z, rotation vector
    tcp_speed: np.ndarray  # vx, vy, vz, wx, wy, wz
    timestamp: float  # controller time since it started
    safety_mode: int  # 1 normal, 3 protective stop, 6/7 system/robot emergency stop ...
    protective_stopped: bool
    emergency_stopped: bool
    program_running: bool  # ur_rtde's control script; False after a watchdog trip, stopScript or a stop

    @property
    def stop_reason(self) -> str | None:
        if self.emergency_stopped:
            return "emergency_stop"
        if self.protective_stopped:
            return "protective_stop"
        return None


class RTDEControl(Protocol):
    """What coplay calls of ``rtde_control.RTDEControlInterface`` (ur_rtde ships no type information)."""

    def setWatchdog(self, min_frequency: float) -> bool: ...
    def kickWatchdog(self) -> bool: ...
    def speedL(self, xd: list[float], acceleration: float, time: float) -> bool: ...
    def speedStop(self, a: float = 10.0) -> bool: ...
    def stopScript(self) -> None: ...
    def isProgramRunning(self) -> bool: ...
    def isPoseWithinSafetyLimits(self, pose: list[float]) -> bool: ...
    def isConnected(self) -> bool: ...
    def disconnect(self) -> None: ...


class RTDEReceive(Protocol):
    """What coplay calls of ``rtde_receive.RTDEReceiveInterface``."""

    def getTimestamp(self) -> float: ...
    def getActualTCPPose(self) -> Sequence[float]: ...
    def getActualTCPSpeed(self) -> Sequence[float]: ...
    def getSafetyMode(self) -> int: ...
    def isProtectiveStopped(self) -> bool: ...
    def isEmergencyStopped(self) -> bool: ...
    def isConnected(self) -> bool: ...
    def disconnect(self) -> None: ...


class URRobot:
    """The UR10 through ``rtde_control.RTDEControlInterface`` and ``rtde_receive.RTDEReceiveInterface``.

    Use it as a context manager: leaving the block for any reason (an exception, Ctrl-C) stops the robot::

        with URRobot("192.168.1.10", mount) as robot:
            while running:
                robot.send_tray_rates(theta_rate, phi_rate)  # faster than watchdog_hz, or kick()

    ``frequency``: RTDE rate (-1: ur_rtde's default, 125 Hz on CB3, 500 Hz on e-Series). ``acceleration``:
    speedL's and speedStop's ``a`` (m/s^2, also used for rad/s^2), by default the limits' ``max_accel``: the ramp
    the lab's governor bounds (``RealTray`` refuses a robot with any other). ``limits``: the tray's limits; a
    command past them (or not finite) is refused. ``timing`` (``LabTiming``): ``watchdog_hz``, the least rate at
    which the controller must hear from us before it stops the program (and the robot); ``command_time``,
    speedL's ``t``;
    ``connect_timeout``, how long each of the controller's three ports may take to answer before connect() gives
    up (s); ``max_silence``, how long the controller's state may stand still (it streams at 125 or 500 Hz) before
    the link counts as lost (s).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        mount: TrayMount | None = None,
        *,
        frequency: float = -1.0,
        acceleration: float | None = None,
        limits: TrayLimits | None = None,
        timing: LabTiming = DEFAULT_TIMING,
    ):
        if mount is None:
            raise TypeError("URRobot needs the calibrated TrayMount (TrayMount.identity() only for tests)")
        if not timing.watchdog_hz > 0:
            raise ValueError("watchdog_hz must be > 0: the controller-side watchdog is not optional")
        self.host, self.mount = host, mount
        self.limits = limits or TrayLimits()
        self.frequency = frequency
        self.acceleration = self.limits.max_accel if acceleration is None else float(acceleration)
        if not (math.isfinite(self.acceleration) and self.acceleration > 0):
            raise ValueError(f"URRobot acceleration must be a finite number of rad/s^2 > 0, got {acceleration!r}")
        self.timing = timing
        self._control: RTDEControl | None = None
        self._receive: RTDEReceive | None = None
        self._stamp: tuple[float, float] | None = None  # (the controller's last timestamp, when it changed here)

    # ---- connection
    @property
    def connected(self) -> bool:
        """Between connect() and close() (the link itself may have dropped since: commands then raise)."""
        return self._control is not None and self._receive is not None

    # Each use reads the interface afresh: a local holding it could outlive close() in a traceback (see close()).
    @property
    def _ctl(self) -> RTDEControl:
        if self._control is None:
            raise RuntimeError("URRobot is not connected (use connect() or a with block)")
        return self._control

    @property
    def _rcv(self) -> RTDEReceive:
        if self._receive is None:
            raise RuntimeError("URRobot is not connected (use connect() or a with block)")
        return self._receive

    def connect(self) -> URRobot:
        """Connect, refuse a robot that is already stopped, upload ur_rtde's control script, arm the watchdog.

        From its return the controller expects ``send_tray_rates`` or ``kick`` at more than ``watchdog_hz``.
        """
        if self.connected:
            return self
        import rtde_control  # the compiled client is only needed with a robot (or its stand-in)
        import rtde_receive

        self._probe()
        watchdog_hz = self.timing.watchdog_hz
        try:
            try:
                self._receive = rtde_receive.RTDEReceiveInterface(self.host, self.frequency)
                self._raise_if_stopped()  # before the control script: a stopped robot would not start it
                self._control = rtde_control.RTDEControlInterface(self.host, self.frequency)
            except RobotStopped:
                raise
            except RuntimeError as e:
                raise RobotUnreachable(f"UR controller at {self.host}: ur_rtde could not connect ({e})") from e
            # Armed last: from here on the controller stops the program if we fall silent for 1 / watchdog_hz.
            if not self._ctl.setWatchdog(watchdog_hz):
                raise RobotUnreachable(f"UR controller at {self.host} refused setWatchdog({watchdog_hz})")
        except BaseException:
            self.close()
            raise
        return self

    def _probe(self) -> None:
        """Fail fast and clearly: within 6 x ``timing.connect_timeout`` (a connect and up to two reads a port).

        ur_rtde's constructors wait without limit for a controller that accepts a connection and then says nothing
        (and hold the interpreter while they do), so each port must first show it is a UR controller's: the
        Dashboard server greets, RTDE answers a protocol-version request, the script port accepts.
        """
        timeout = self.timing.connect_timeout
        for port in (DASHBOARD_PORT, RTDE_PORT, SCRIPT_PORT):
            try:
                with socket.create_connection((self.host, port), timeout=timeout) as conn:
                    conn.settimeout(timeout)
                    if port == DASHBOARD_PORT:
                        answer = _read_line(conn, time.monotonic() + timeout)
                        if not answer.startswith(DASHBOARD_GREETING):
                            raise ConnectionError(f"it greeted with {answer[:60]!r}, not as a UR Dashboard server")
                    elif port == RTDE_PORT:
                        conn.sendall(struct.pack(">HBH", 5, RTDE_REQUEST_PROTOCOL_VERSION, 2))
                        size, kind = struct.unpack(">HB", _read_exactly(conn, 3))
                        if kind != RTDE_REQUEST_PROTOCOL_VERSION:
                            raise ConnectionError(f"it answered an RTDE protocol request with message type {kind}")
            except OSError as e:  # socket.timeout and ConnectionError included
                raise RobotUnreachable(
                    f"UR controller at {self.host} does not answer as one on port {port} within "
                    f"{timeout} s ({e or type(e).__name__}); it needs Dashboard {DASHBOARD_PORT}, "
                    f"RTDE {RTDE_PORT} and script {SCRIPT_PORT} (robot on, network, remote control)"
                ) from e

    def close(self) -> None:
        """speedStop, stopScript, disconnect. Raises nothing but a Ctrl-C that came during it, and that only once
        every step has run; safe to repeat: it runs in finally blocks.

        With the connection lost it only disconnects: ur_rtde's commands then retry reconnecting without end, and
        the controller's watchdog has stopped the robot already. The interfaces are released here too: ur_rtde's
        destructor sleeps 0.5 s holding the GIL, which must not happen later at a random garbage collection (no
        method keeps them in a local that a traceback could hold). Takes about 2 s.
        """
        control, receive = self._control, self._receive
        self._control = self._receive = None
        self._stamp = None
        steps: list[Callable[[], object]] = []
        if control is not None:
            steps = [control.speedStop, control.stopScript] if _alive(control) else []
            steps.append(control.disconnect)
        if receive is not None:
            steps.append(receive.disconnect)
        interrupted: BaseException | None = None
        for step in steps:
            try:
                step()
            except Exception:  # one failing step must not keep the next from running
                pass
            except BaseException as error:  # a second Ctrl-C: finish stopping first, then let it through
                interrupted = interrupted or error
        del steps, control, receive
        if interrupted is not None:
            raise interrupted

    def __enter__(self) -> URRobot:
        return self.connect()

    def __exit__(self, *exc: object) -> None:
        self.close()  # on any exit, KeyboardInterrupt included; the exception then propagates

    # ---- commands
    def _require(self) -> None:
        """Check the link: on a dead one ur_rtde would answer True (kick) or hang (speedStop).

        ur_rtde can go on saying it is connected to a controller that has died or hangs (its sockets are still
        open): the controller's clock, which every state it streams carries, must also have moved within
        ``timing.max_silence``.
        """
        if not self.connected:
            raise RuntimeError("URRobot is not connected (use connect() or a with block)")
        if not (_alive(self._ctl) and _alive(self._rcv)):
            raise RobotLost(f"lost the connection to the UR controller at {self.host}")
        stamp, now = float(self._rcv.getTimestamp()), time.monotonic()
        if self._stamp is None or stamp != self._stamp[0]:
            self._stamp = (stamp, now)
        elif now - self._stamp[1] > self.timing.max_silence:
            raise RobotLost(
                f"lost the connection to the UR controller at {self.host}: its state has not changed for "
                f"{now - self._stamp[1]:.2f} s (it streams every 8 ms or faster)"
            )

    def send_tray_rates(self, theta_rate: float, phi_rate: float, theta: float = 0.0, phi: float = 0.0) -> bool:
        """Turn the tray at these rates (rad/s) until the next call; this also feeds the watchdog.

        Returns whether the controller took the command (False: its program is not running, e.g. after a
        watchdog trip). Raises ``RobotStopped`` on a protective or emergency stop: the run is over until the
        operator clears it, so it must not be mistaken for a dropped command. Raises ``BadCommand``, having told
        the robot to stop, for a rate or an angle that is not finite or is past the limits.
        """
        self._require()
        problem = self._bad_command(theta_rate, phi_rate, theta, phi)
        if problem is None:
            twist = self.mount.tcp_speed(theta_rate, phi_rate, theta, phi).tolist()
            if not all(math.isfinite(v) for v in twist):
                problem = f"the twist {twist} is not finite"
        with self._link():
            if problem is not None:
                self._ctl.speedStop(self.acceleration)
                raise BadCommand(f"refused to send the tray command: {problem}; the robot was told to stop")
            self._raise_if_stopped()
            ok = self._ctl.speedL(twist, self.acceleration, self.timing.command_time)
            if not ok:
                self._raise_if_stopped()
            return bool(ok)

    @contextlib.contextmanager
    def _link(self) -> Iterator[None]:
        """ur_rtde's own errors on a link that broke during a call (it tries to reconnect, and raises a
        RuntimeError when that times out) are RobotLost: the controller's watchdog has stopped the robot."""
        try:
            yield
        except (RobotStopped, BadCommand):
            raise
        except RuntimeError as error:
            raise RobotLost(f"lost the connection to the UR controller at {self.host} ({error})") from error

    def _bad_command(self, theta_rate: float, phi_rate: float, theta: float, phi: float) -> str | None:
        """What is wrong with a command, or None. Comparisons written so that NaN fails them."""
        top, tilt = self.limits.max_rate * (1 + 1e-9), self.limits.max_angle + ANGLE_SLACK
        for name, value, bound, unit in (("theta_rate", theta_rate, top, "rad/s"), ("phi_rate", phi_rate, top, "rad/s"),
                                         ("theta", theta, tilt, "rad"), ("phi", phi, tilt, "rad")):  # fmt: skip
            if not (isinstance(value, int | float | np.floating) and abs(value) <= bound):
                return f"{name} = {value!r} is not a number within +-{bound:.4g} {unit}"
        return None

    def _raise_if_stopped(self) -> None:
        if self._rcv.isEmergencyStopped():
            raise RobotStopped("emergency_stop")
        if self._rcv.isProtectiveStopped():
            raise RobotStopped("protective_stop")

    def pose_within_safety_limits(self) -> bool:
        """Whether the controller's safety configuration allows the TCP's pose now (``isPoseWithinSafetyLimits``)."""
        self._require()
        with self._link():
            return bool(self._ctl.isPoseWithinSafetyLimits(list(self._rcv.getActualTCPPose())))

    def kick(self) -> bool:
        """Feed the watchdog without moving (while the run is paused but coplay is alive)."""
        self._require()
        with self._link():
            return bool(self._ctl.kickWatchdog())

    def stop(self) -> bool:
        """Decelerate the tray to rest (speedStop, at ``acceleration``); the control script keeps running."""
        self._require()
        with self._link():
            return bool(self._ctl.speedStop(self.acceleration))

    def status(self) -> RobotStatus:
        self._require()  # a lost connection leaves the last state in place: never report it as current
        with self._link():
            return self._status()

    def _status(self) -> RobotStatus:
        return RobotStatus(
            tcp_pose=np.array(self._rcv.getActualTCPPose()),
            tcp_speed=np.array(self._rcv.getActualTCPSpeed()),
            timestamp=float(self._rcv.getTimestamp()),
            safety_mode=int(self._rcv.getSafetyMode()),
            protective_stopped=bool(self._rcv.isProtectiveStopped()),
            emergency_stopped=bool(self._rcv.isEmergencyStopped()),
            program_running=bool(self._ctl.isProgramRunning()),
        )


def _read_line(conn: socket.socket, deadline: float) -> bytes:
    """One line from the socket, or what came before the deadline (socket.timeout if nothing did)."""
    data = b""
    while b"\n" not in data and time.monotonic() < deadline:
        chunk = conn.recv(256)
        if not chunk:
            break
        data += chunk
    return data.split(b"\n", 1)[0]


def _read_exactly(conn: socket.socket, n: int) -> bytes:
    data = b""
    while len(data) < n:
        chunk = conn.recv(n - len(data))
        if not chunk:
            raise ConnectionError(f"the connection closed after {len(data)} of {n} bytes")
        data += chunk
    return data


def _alive(interface: RTDEControl | RTDEReceive) -> bool:
    try:
        return bool(interface.isConnected())
    except Exception:
        return False
