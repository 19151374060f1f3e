"""The lab's real-time loop, in a process of its own: no thread of the learner can starve it.

A Python thread that feeds the robot's watchdog shares one interpreter with
learning, compilation, recording and logging: a 300 ms hold of the GIL (torch's
first compile, a garbage collection of a large buffer) starves it, the
controller's watchdog trips, and the session stops. So the frame clock, the
mocap reader, the governor, the commands and the watchdog live in one child
process (``RealtimeTray``), which holds the robot and the mocap, and the session
drives it through a pipe:

- ``RealtimeTray`` is the session's ``Tray``: ``apply``, ``reset``, ``state``,
  ``check_state``, ``end_trial``, ``close`` are requests that the child carries
  out on its ``RealTray`` and answers; exceptions come back as they were raised.
  ``mocap.require(body)`` gives the person's handheld tray to ``OptiTrackHuman``.
- Between requests the child kicks the watchdog every ``LabTiming.idle_interval``
  (the controller then stops the robot only if this process dies or hangs) and
  holds the tray to the governor's promise: a command is carried out for at most
  its frame plus ``LabTiming.command_gap``. A session that has not sent the next command
  by then gets its tray stopped, with a ``command_late`` safety event in the
  next frame's result.
- Before it says it is ready, it runs the tray's pre-flight (``RealTray.preflight``:
  the robot's pose within its safety limits, a jog on each axis whose sign mocap
  must confirm).
- The session's end, an exception, a closed pipe (the session died) or Ctrl-C
  (ignored by the child: the session tells it) all end in ``speedStop``,
  ``stopScript`` and disconnect, in the child.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import pickle
import signal
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from coplay.clock.timing import DEFAULT_TIMING, LabTiming
from coplay.core.config import MazeConfig
from coplay.core.errors import CoplayError
from coplay.hardware.calibration import Calibration
from coplay.physics.tray import FrameResult


@dataclass(frozen=True)
class LabSpec:
    """What the real-time process needs to build the lab's tray (everything picklable)."""

    calibration: Calibration
    maze: MazeConfig
    robot_host: str
    robot_options: dict[str, Any] = field(default_factory=dict)  # URRobot's keywords (mount and limits are added)
    mocap_options: dict[str, Any] = field(default_factory=dict)  # OptiTrackMocap's keywords (axes are added)
    tray_options: dict[str, Any] = field(default_factory=dict)  # RealTray's keywords (human_seats, angle_margin, ...)
    log_file: str | None = None  # the session's lab.log: the child appends its safety events there too
    # Every wait, deadline and watchdog period, for the robot, the mocap, the tray and the child's loop alike (the
    # watchdog's kicks while the session thinks are its idle_interval).
    timing: LabTiming = DEFAULT_TIMING
    nice: int = -10  # the child's scheduling priority, where the OS allows it (root, CAP_SYS_NICE)


class RealtimeFailed(CoplayError, RuntimeError):
    """The real-time process did not start, did not answer in time, or died: the robot is stopped by its watchdog."""


class _RemoteMocap:
    """``require`` answered by the real-time process's mocap, for a partner in this process (OptiTrackHuman)."""

    def __init__(self, tray: RealtimeTray) -> None:
        self._tray = tray

    def require(self, body_id: int, now: float | None = None) -> Any:
        return self._tray._call("require", body_id, timeout=self._tray.spec.timing.remote_require_timeout)


class RealtimeTray:
    """The lab's tray, run by a child process that owns the robot and the mocap. Use it as a context manager.

    ``config`` is the maze as the tray plays it (the calibration's measured goal included). ``stats()`` gives the
    frame clock's figures and every frame's latency; a late command that the child stopped comes back as a
    ``command_late`` event of the next frame. ``mocap.require`` reads the child's mocap. Its waits are the spec's
    ``timing`` (``start_timeout``, ``answer_margin``, ...).
    """

    def __init__(self, spec: LabSpec) -> None:
        self.spec = spec
        self.mocap = _RemoteMocap(self)
        self.config: MazeConfig = spec.maze
        self.niceness: int | None = None  # the child's scheduling priority once started (negative: ahead of others)
        self._process: Any = None
        self._conn: Any = None
        self._sequence = 0  # each request's number: an answer to an earlier, interrupted one is dropped
        self._failure: RealtimeFailed | None = None  # why the child is gone, for every later request

    # -- the child's life ----------------------------------------------------------------------------------------
    def start(self) -> RealtimeTray:
        """Start the child: it connects the mocap, then the robot (arming its watchdog), and says it is ready."""
        if self._process is not None:
            return self
        context = multiprocessing.get_context("spawn")  # not fork: the session's threads (torch, natnet) stay here
        self._conn, child = context.Pipe()
        self._process = context.Process(target=serve, args=(child, self.spec), name="coplay-realtime", daemon=True)
        try:
            self._process.start()
        except BaseException:
            self._process = None
            self._conn.close()
            self._conn = None
            raise
        finally:
            child.close()
        try:
            ready = self._answer("start", self.spec.timing.start_timeout)
            self.config, self.niceness = ready["config"], ready["nice"]
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> None:
        """Stop the robot and end the child (it stops the robot on its own way out too); safe to repeat."""
        process, conn, timing = self._process, self._conn, self.spec.timing
        self._process = self._conn = None
        if process is None:
            return
        with contextlib.suppress(OSError, EOFError, ValueError):
            conn.send((-1, "close"))
        process.join(timeout=timing.close_wait)
        if process.is_alive():  # busy with a request (a reset): SIGTERM ends it there, and stops the robot
            process.terminate()
            process.join(timeout=timing.terminate_wait)  # URRobot.close takes about 2 s
        if process.is_alive():
            process.kill()  # the controller's watchdog stops the robot
            process.join(timeout=timing.kill_wait)
        conn.close()

    def __enter__(self) -> RealtimeTray:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- requests ------------------------------------------------------------------------------------------------
    def _call(self, name: str, *args: Any, timeout: float) -> Any:
        if self._conn is None:
            raise self._failure or RealtimeFailed("the real-time process is not running (use start() or a with block)")
        self._sequence += 1
        try:
            self._conn.send((self._sequence, name, *args))
        except (BrokenPipeError, ConnectionResetError) as error:
            # The child's end closed: it exited, or is exiting, before it read this. The same death as an EOF on
            # the answer, which is what a send just before the child's end closes meets instead.
            raise self._failed(f"it died before {name!r} reached it ({error})") from None
        except (OSError, ValueError) as error:
            raise self._failed(f"could not send {name!r} to it ({error})") from None
        return self._answer(name, timeout + self.spec.timing.answer_margin, self._sequence)

    def _answer(self, name: str, timeout: float, sequence: int = 0) -> Any:
        deadline = time.monotonic() + timeout
        while True:
            try:
                if not self._conn.poll(max(0.0, deadline - time.monotonic())):
                    raise self._failed(f"it did not answer {name!r} within {timeout:.1f} s")
                number, kind, value = self._conn.recv()
            except (EOFError, OSError):
                raise self._failed(f"it died while doing {name!r}") from None
            except Exception as error:  # an answer that does not unpickle here
                raise self._failed(
                    f"its answer to {name!r} could not be read ({type(error).__name__}: {error})"
                ) from None
            if number == sequence:
                break  # else: the answer to a request whose caller was interrupted (Ctrl-C): dropped
        if kind == "error":
            raise value
        return value

    def _failed(self, why: str) -> RealtimeFailed:
        process = self._process
        if process is not None and process.is_alive():
            process.kill()  # a hung child: the controller's watchdog stops the robot within its period
        if process is not None:
            process.join(timeout=self.spec.timing.failure_wait)
        code = None if process is None else process.exitcode
        conn, self._process, self._conn = self._conn, None, None
        if conn is not None:
            conn.close()
        self._failure = RealtimeFailed(
            f"the real-time process failed: {why} (exit code {code}); the robot's watchdog stops it"
        )
        return self._failure

    def apply(self, theta_rate: float, phi_rate: float) -> FrameResult:
        # As given: RealTray makes a command that is not a finite number its bad_command.
        return self._call("apply", theta_rate, phi_rate, timeout=self.config.frame_duration)

    def reset(self, state: np.ndarray) -> np.ndarray:
        return self._call("reset", np.asarray(state, dtype=float), timeout=self.spec.timing.reset_timeout)

    def check_state(self, state: np.ndarray) -> None:
        self._call("check_state", np.asarray(state, dtype=float), timeout=0.0)

    def state(self) -> np.ndarray:
        return self._call("state", timeout=0.0)

    def end_trial(self) -> None:
        if self._conn is None:
            return  # the child is gone (its failure was raised already): the controller's watchdog stopped the robot
        self._call("end_trial", timeout=0.0)

    def scene(self) -> None:
        """Nothing to draw: the real tray has no MuJoCo model."""
        return None

    def stats(self) -> dict[str, Any]:
        """The frame clock's frames, overruns and jitter, every frame's latency (s), and the late commands."""
        return self._call("stats", timeout=0.0)


# -- the child ---------------------------------------------------------------------------------------------------


def serve(conn: Any, spec: LabSpec) -> None:
    """The real-time process: build the lab, say ready, answer requests, keep the watchdog and the hold."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the session's; it tells this process through the pipe
    signal.signal(signal.SIGTERM, _exit_now)  # a close() that finds it busy, or the OS: stop the robot on the way out
    from coplay.clock.safety import lab_log, log

    if spec.log_file is not None:
        lab_log(spec.log_file)
    try:
        os.nice(spec.nice)
    except OSError as error:  # unprivileged: it still cannot be starved by the session's threads, only by the OS
        log.warning("the real-time process runs at normal priority (%s): run as root or with CAP_SYS_NICE", error)
    from coplay.hardware.mocap import AxisMap, OptiTrackMocap
    from coplay.hardware.real_tray import RealTray
    from coplay.hardware.robot import TrayMount, URRobot

    calibration, robot, mocap = spec.calibration, None, None
    try:
        try:
            axes = AxisMap.from_dict(calibration.axes) if calibration.axes else AxisMap.y_up()
            mocap = OptiTrackMocap(**spec.mocap_options, axes=axes, timing=spec.timing)
            robot = URRobot(spec.robot_host, TrayMount.from_dict(calibration.mount), limits=spec.maze.limits,
                            timing=spec.timing, **spec.robot_options)  # fmt: skip
            mocap.start()  # before the robot: its watchdog is armed the moment it connects
            robot.connect()
            tray = RealTray(robot, mocap, calibration, config=spec.maze, timing=spec.timing, **spec.tray_options)
            tray.preflight()
        except Exception as error:
            _send(conn, 0, "error", error)
            return
        _send(conn, 0, "ok", {"config": tray.config, "nice": os.nice(0)})
        _Loop(conn, tray, robot, mocap, spec.timing.idle_interval).run()
    finally:
        # Each in its own finally: a SIGTERM during URRobot.close (its SystemExit is raised once every step ran)
        # must not skip the mocap's shutdown, whose natnet threads would otherwise keep this process alive.
        try:
            if robot is not None:
                robot.close()
        finally:
            try:
                if mocap is not None:
                    mocap.close()
            finally:
                conn.close()


def _exit_now(signum: int, frame: Any) -> None:
    raise SystemExit(f"the real-time process got signal {signum}")


def _send(conn: Any, number: int, kind: str, value: Any) -> None:
    """Answer request ``number``; an error that would not come back whole becomes a RealtimeFailed naming it."""
    if kind == "error":
        try:
            pickle.loads(pickle.dumps(value))
        except Exception:
            value = RealtimeFailed(f"{type(value).__name__}: {value}")
    try:
        conn.send((number, kind, value))
    except Exception as error:  # an answer that does not pickle must not kill the loop: say so instead
        if isinstance(error, OSError | EOFError):
            raise
        conn.send((number, "error", RealtimeFailed(f"could not send the answer {value!r}: {error}")))


class _Loop:
    """Requests from the session, and what must happen while none comes."""

    def __init__(self, conn: Any, tray: Any, robot: Any, mocap: Any, idle_interval: float) -> None:
        self.conn, self.tray, self.robot, self.mocap = conn, tray, robot, mocap
        self.idle_interval = idle_interval
        self.late: list[dict[str, Any]] = []  # events of stops between frames, not yet handed back with a frame
        self._idled = time.monotonic()

    def run(self) -> None:
        while True:
            try:
                ready = self.conn.poll(max(0.0, self._idled + self.idle_interval - time.monotonic()))
                request = self.conn.recv() if ready else None
            except (EOFError, OSError):
                return  # the session is gone: stop (the finally in serve)
            if request is not None:
                number, name, *args = request
                if name == "close":
                    return
                try:
                    answer = ("ok", self._handle(name, args))
                except Exception as error:
                    answer = ("error", error)
                _send(self.conn, number, *answer)
            if time.monotonic() >= self._idled + self.idle_interval:  # however often requests come
                self._idle()

    def _handle(self, name: str, args: list[Any]) -> Any:
        tray = self.tray
        if name == "apply":
            result = tray.apply(*args)
            if self.late:
                result = result._replace(events=(*self.late, *result.events))
                self.late = []
            return result
        if name == "require":
            return self.mocap.require(*args)
        if name == "stats":
            return {**tray.clock.stats(), "latencies": list(tray.latencies)}
        if name in ("reset", "check_state", "state", "end_trial"):
            self.late = []  # a late stop between trials is no trial's event
            return getattr(tray, name)(*args)
        raise ValueError(f"the real-time process has no request {name!r}")

    def _idle(self) -> None:
        """Kick the watchdog; watch a tray that still moves, and stop it if it is lost, past its limits, or its
        next command is later than the governor allowed for."""
        from coplay.clock.safety import log, safety_event
        from coplay.hardware.robot import RobotLost

        self._idled = time.monotonic()
        try:
            if self.tray.moving:
                problem = self.tray.check_between_frames()
                if problem is None and self._idled + self.idle_interval > self.tray.hold_until:
                    problem = ("command_late", "no command by the end of the frame's hold: stopped")
                if problem is not None:
                    self.tray.end_trial()
                    self.late.append(safety_event(*problem))
            self.robot.kick()
        except RobotLost:
            pass  # the next request reports it, as robot_lost
        except Exception:  # the loop must go on answering; lab.log says what went wrong
            log.exception("the real-time process's idle duties failed")
