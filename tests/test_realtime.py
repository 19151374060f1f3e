"""The real-time process's loop on its own, in a thread over a real pipe, with a tray and robot that only take notes.

The whole process (spawned, with the real ur_rtde and natnet clients) is tested in twin mode in test_lab_session.
"""

import multiprocessing
import threading
import time

import pytest

from coplay.hardware.real_tray import TrayFault
from coplay.hardware.realtime import _Loop
from coplay.physics.tray import FrameResult


class Tray:
    """What the loop uses of RealTray: a frame moves the tray for ``hold`` s past its end."""

    def __init__(self, hold: float) -> None:
        self.hold, self.moving, self.hold_until, self.calls = hold, False, 0.0, []

    def apply(self, theta_rate, phi_rate):
        self.calls.append("apply")
        self.moving, self.hold_until = True, time.monotonic() + self.hold
        return FrameResult([0.0] * 8, False, (theta_rate, phi_rate), (False, False))

    def end_trial(self):
        self.calls.append("stop")
        self.moving = False

    def check_between_frames(self):
        return self.problem

    problem = None

    def reset(self, state):
        raise TrayFault("the reset did not finish")


class Robot:
    def __init__(self) -> None:
        self.kicks = 0

    def kick(self):
        self.kicks += 1
        return True


@pytest.fixture
def loop():
    session, child = multiprocessing.Pipe()
    tray, robot = Tray(hold=0.05), Robot()
    runner = _Loop(child, tray, robot, mocap=None, idle_interval=0.01)
    thread = threading.Thread(target=runner.run, daemon=True)
    thread.start()
    yield session, tray, robot, thread
    session.close()
    thread.join(timeout=2)


def ask(session, *request, number=7):
    session.send((number, *request))
    assert session.poll(2.0), f"no answer to {request}"
    answered, kind, value = session.recv()
    assert answered == number, "the answer names its request"
    return kind, value


@pytest.mark.timeout(20)
def test_the_watchdog_is_kicked_while_the_session_thinks(loop):
    session, tray, robot, _ = loop
    time.sleep(0.2)
    assert robot.kicks >= 8, "about every idle_interval (10 ms), with no request coming"


@pytest.mark.timeout(20)
def test_a_late_command_stops_the_tray_and_is_reported_with_the_next_frame(loop):
    session, tray, robot, _ = loop
    kind, first = ask(session, "apply", 0.5, 0.0)
    assert kind == "ok" and first.events == ()
    time.sleep(0.2)  # the session stalls past the frame's hold (50 ms here)
    assert tray.calls == ["apply", "stop"], "stopped by the loop, not left to the controller's watchdog"
    kind, second = ask(session, "apply", 0.5, 0.0)
    assert [e["kind"] for e in second.events] == ["command_late"]
    _, third = ask(session, "apply", 0.5, 0.0)
    assert third.events == (), "reported once"


@pytest.mark.timeout(20)
def test_a_command_in_time_is_not_stopped(loop):
    session, tray, robot, _ = loop
    for _ in range(5):
        ask(session, "apply", 0.5, 0.0)
        time.sleep(0.01)
    assert "stop" not in tray.calls


@pytest.mark.timeout(20)
def test_errors_come_back_as_raised_and_the_loop_goes_on(loop):
    session, tray, robot, _ = loop
    kind, error = ask(session, "reset", [0.0] * 8)
    assert kind == "error" and isinstance(error, TrayFault) and "did not finish" in str(error)
    kind, error = ask(session, "fly")
    assert kind == "error" and "no request 'fly'" in str(error)
    assert ask(session, "apply", 0.1, 0.1)[0] == "ok"


@pytest.mark.timeout(20)
def test_the_loop_ends_when_the_session_goes_away_or_says_close(loop):
    session, tray, robot, thread = loop
    session.close()  # the session died: the pipe's other end sees EOF, and serve() stops the robot
    thread.join(timeout=2)
    assert not thread.is_alive()


def test_the_errors_a_request_can_raise_come_back_whole_through_the_pipe():
    import pickle

    from coplay.hardware.mocap import BadMeasurement, MocapFailed, TrackingLost
    from coplay.hardware.robot import BadCommand, RobotLost, RobotStopped

    errors = [TrackingLost("body 2 not tracked", 2), BadMeasurement("not finite", 1), MocapFailed("dead", None)]
    errors += [RobotStopped("protective_stop"), RobotLost("lost"), BadCommand("refused"), TrayFault("stuck")]
    for error in errors:
        back = pickle.loads(pickle.dumps(error))
        assert type(back) is type(error) and str(back) == str(error)
        assert getattr(back, "reason", None) == getattr(error, "reason", None)
        assert getattr(back, "body_id", None) == getattr(error, "body_id", None)
        assert getattr(back, "kind", None) == getattr(error, "kind", None)


def test_every_hardware_error_is_a_coplay_error_and_the_builtin_it_was_and_comes_back_whole():
    import pickle

    from coplay.core.errors import ConfigError, CoplayError
    from coplay.hardware.calibration import CalibrationError
    from coplay.hardware.mocap import BadMeasurement, MocapFailed, TrackingLost
    from coplay.hardware.realtime import RealtimeFailed
    from coplay.hardware.robot import BadCommand, RobotLost, RobotStopped
    from coplay.lab.session import SessionConfigError

    errors = {CalibrationError("damaged"): ValueError, RobotStopped("emergency_stop"): RuntimeError,
              RobotLost("lost"): ConnectionError, BadCommand("refused"): ValueError, TrayFault("stuck"): RuntimeError,
              TrackingLost("gone", 3): Exception, BadMeasurement("far", 1): TrackingLost,
              MocapFailed("dead", None): TrackingLost, RealtimeFailed("hung"): RuntimeError,
              SessionConfigError("bad"): ConfigError}  # fmt: skip
    for error, builtin in errors.items():
        assert isinstance(error, CoplayError) and isinstance(error, builtin), type(error).__mro__
        back = pickle.loads(pickle.dumps(error))
        assert type(back) is type(error) and str(back) == str(error) and back.args == error.args


@pytest.mark.timeout(20)
def test_a_tray_lost_during_the_hold_is_stopped_at_once(loop):
    session, tray, robot, _ = loop
    tray.hold = 5.0  # a long hold: only the watch can stop it
    ask(session, "apply", 0.5, 0.0)
    tray.problem = ("tracking_lost", "body 2 not tracked")
    time.sleep(0.1)
    assert tray.calls == ["apply", "stop"]
    _, result = ask(session, "apply", 0.5, 0.0)
    assert [e["kind"] for e in result.events] == ["tracking_lost"]


def test_an_answer_to_an_interrupted_request_is_dropped():
    from types import SimpleNamespace

    from coplay.clock.timing import LabTiming
    from coplay.core.config import MazeConfig
    from coplay.hardware.realtime import RealtimeTray

    tray = RealtimeTray(SimpleNamespace(maze=MazeConfig(), tray_options={}, timing=LabTiming()))
    tray._conn, child = multiprocessing.Pipe()
    child.send((1, "ok", "the answer to an apply whose caller Ctrl-C interrupted"))
    child.send((2, "ok", None))
    tray._sequence = 1
    assert tray._call("end_trial", timeout=1.0) is None
    assert child.recv() == (2, "end_trial")


def test_an_error_that_would_not_come_back_whole_comes_back_named():
    from coplay.hardware.realtime import RealtimeFailed, _send

    class Unreadable(Exception):  # like natnet's NatNetNetworkError: pickles, but does not unpickle
        def __init__(self, what, multicast, error):
            super().__init__(f"{what} socket: {error}")

    session, child = multiprocessing.Pipe()
    _send(child, 3, "error", Unreadable("Command", False, OSError("cannot assign requested address")))
    number, kind, error = session.recv()
    assert (number, kind) == (3, "error") and isinstance(error, RealtimeFailed)
    assert "Unreadable: Command socket: cannot assign requested address" in str(error)
