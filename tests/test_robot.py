"""coplay.hardware.robot: the tray geometry by hand, and URRobot through the real ur_rtde against a controller stand-in.

Every test has a timeout: a stand-in that answers wrongly makes ur_rtde wait up to 300 s for "done", and a call on
a dead link can retry forever inside C++. Those never return to Python, so the ur_rtde tests use the "thread"
method, which ends the whole run, where the "signal" one would never fire.
"""

import functools
import math
import threading
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from coplay.clock.timing import LabTiming
from coplay.core.errors import CoplayError
from coplay.hardware.calibrate import rotation_vector_matrix
from coplay.hardware.robot import (
    BadCommand,
    RobotLost,
    RobotStatus,
    RobotStopped,
    RobotUnreachable,
    TrayMount,
    URRobot,
)
from tests.standins.ur_controller import (
    E_SERIES,
    IntegratingPlant,
    URControllerStandIn,
    _Controller,
    _listen_somewhere,
)

LOG_RESOLUTION = 1e-4  # s: the stand-in controller rounds its log times to 4 decimals

# The tray turned 90 degrees about base z (tray x = base y, tray y = -base x), centre 5 cm along x and 10 cm above.
ROTATED = TrayMount(np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), np.array([0.05, 0.0, 0.1]))


# ---- the geometry, against hand computation


@pytest.mark.timeout(10)
def test_identity_mount_turns_the_tcp_in_place():
    np.testing.assert_allclose(TrayMount.identity().tcp_speed(0.2, -0.1), [0, 0, 0, 0.2, -0.1, 0])


@pytest.mark.timeout(10)
def test_offset_centre_moves_the_tcp_around_it():
    mount = TrayMount(np.eye(3), np.array([0.0, 0.0, 0.1]))  # centre 10 cm above the TCP
    # omega = (0.2, 0, 0); TCP at (0, 0, -0.1) from the centre: omega x r = (0, 0.02, 0).
    np.testing.assert_allclose(mount.tcp_speed(0.2, 0.0), [0, 0.02, 0, 0.2, 0, 0], atol=1e-12)
    # omega = (0, 0.3, 0): omega x (0, 0, -0.1) = (-0.03, 0, 0).
    np.testing.assert_allclose(mount.tcp_speed(0.0, 0.3), [-0.03, 0, 0, 0, 0.3, 0], atol=1e-12)


@pytest.mark.timeout(10)
def test_rotated_mount_with_offset_centre():
    # theta about tray x = base y: omega = (0, 0.3, 0); r = -c = (-0.05, 0, -0.1); omega x r = (-0.03, 0, 0.015).
    np.testing.assert_allclose(ROTATED.tcp_speed(0.3, 0.0), [-0.03, 0, 0.015, 0, 0.3, 0], atol=1e-12)
    # phi about tray y = -base x: omega = (-0.2, 0, 0); omega x r = (0, -0.02, 0).
    np.testing.assert_allclose(ROTATED.tcp_speed(0.0, 0.2), [0, -0.02, 0, -0.2, 0, 0], atol=1e-12)


@pytest.mark.timeout(10)
@pytest.mark.parametrize(
    "matrix",
    [np.diag([1.0, 1.0, -1.0]), 2 * np.eye(3), np.array([[1.0, 0.1, 0], [0, 1, 0], [0, 0, 1]]), np.eye(2)],
    ids=["reflection", "scaled", "sheared", "2x2"],
)
def test_mount_rejects_a_non_rotation(matrix):
    with pytest.raises(ValueError, match="rotation"):
        TrayMount(matrix, np.zeros(3))


@pytest.mark.timeout(10)
def test_mount_round_trips_through_a_dict():
    again = TrayMount.from_dict(ROTATED.to_dict())
    np.testing.assert_array_equal(again.base_from_tray, ROTATED.base_from_tray)
    np.testing.assert_array_equal(again.center_offset, ROTATED.center_offset)
    with pytest.raises(ValueError):
        ROTATED.base_from_tray[0, 0] = 1.0  # frozen means frozen


@pytest.mark.timeout(10)
def test_stop_reason():
    def status(protective, emergency):
        return RobotStatus(np.zeros(6), np.zeros(6), 0.0, 1, protective, emergency, True)

    assert status(False, False).stop_reason is None
    assert status(True, False).stop_reason == "protective_stop"
    assert status(False, True).stop_reason == "emergency_stop"
    assert status(True, True).stop_reason == "emergency_stop"


@pytest.mark.timeout(10)
def test_robot_needs_a_mount():
    with pytest.raises(TypeError, match="TrayMount"):
        URRobot("127.0.0.1")


# ---- the stand-in's own clock


@pytest.mark.timeout(10)
def test_standin_reports_the_time_its_plant_was_stepped_to():
    """The reported timestamp and the integrated motion share one clock reading, even when a tick waits for the lock.

    (It used to read the clock twice, once before and once under the lock, and a tick held up between the two made
    rates from reported poses and timestamps a few percent slow: a flaky test_tray_turns_at_the_commanded_rates.)
    """
    steps = []
    ctl = _Controller(lambda dt, speed: steps.append(dt) or np.zeros(6), E_SERIES)
    start = ctl.t0 + 1.0
    ctl.tick(start)
    holder = threading.Thread(target=lambda: (ctl.lock.acquire(), time.sleep(0.05), ctl.lock.release()))
    with ctl.lock:
        holder.start()  # it now waits for the lock and then holds it for 50 ms
    time.sleep(0.01)
    for k in range(1, 6):
        ctl.tick(start + 0.002 * k)  # the first of these waits for the holder
    holder.join()
    assert ctl.time == pytest.approx(1.0 + 0.010, abs=1e-9)
    assert math.fsum(steps[1:]) == pytest.approx(ctl.time, abs=1e-9)  # steps[0] is the initial pose (dt 0)


# ---- the real ur_rtde clients against the stand-in


@pytest.fixture(scope="module")
def standin_process():
    """One stand-in process for the module: its start was most of a short test's cost."""
    with URControllerStandIn(host=None) as s:  # a free 127/8 address: the ports are fixed, other runs may hold them
        yield s


@pytest.fixture
def standin(standin_process):
    """A controller as just started (its log, safety, program and pose fresh), in the module's process."""
    if standin_process._process is None:  # a test stopped it
        standin_process.start()
    standin_process.request("reset")
    return standin_process


def drive(robot, theta_rate, phi_rate, seconds, hz=50.0):
    """Send the rates at hz for this long, the way the play loop does."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        assert robot.send_tray_rates(theta_rate, phi_rate)
        time.sleep(1.0 / hz)


def idle(robot, seconds, hz=50.0):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        robot.kick()
        time.sleep(1.0 / hz)


def pose_still(standin, seconds=0.2, robot=None):
    """Whether the stand-in's TCP stays put for this long (kicking the watchdog meanwhile if robot is given)."""
    before = np.array(standin.state()["pose"])
    if robot:
        idle(robot, seconds)
    else:
        time.sleep(seconds)
    return np.allclose(np.array(standin.state()["pose"]), before, atol=1e-9)


@pytest.mark.timeout(30, method="thread")
def test_tray_turns_at_the_commanded_rates(standin):
    theta, phi = 0.3, -0.2
    with URRobot(standin.host, ROTATED, acceleration=2.0) as robot:
        drive(robot, theta, phi, 0.3)  # past the acceleration ramp
        s0 = robot.status()
        drive(robot, theta, phi, 0.5)
        s1 = robot.status()
        twist = ROTATED.tcp_speed(theta, phi)
        dt = s1.timestamp - s0.timestamp
        assert 0.4 < dt < 0.8
        np.testing.assert_allclose(s1.tcp_speed, twist, atol=1e-9)
        # Orientation: R1 = exp(omega dt) R0 with omega in the base frame; position: p1 = p0 + v dt (speedL).
        turned = rotation_vector_matrix(s1.tcp_pose[3:]) @ rotation_vector_matrix(s0.tcp_pose[3:]).T
        np.testing.assert_allclose(
            turned, rotation_vector_matrix(twist[3:] * dt), atol=0.01 * np.linalg.norm(twist) * dt
        )
        np.testing.assert_allclose(s1.tcp_pose[:3] - s0.tcp_pose[:3], twist[:3] * dt, atol=0.02 * 0.04 * dt)
        assert s1.program_running and s1.stop_reason is None and s1.safety_mode == 1
    speedls = [e for e in standin.log() if e["event"] == "command" and e["name"] == "speedL"]
    np.testing.assert_allclose(speedls[-1]["doubles"], [*twist, 2.0, 0.0])  # xd, acceleration, time
    assert standin.commands()[0] == "setWatchdog"
    assert [e["doubles"][0] for e in standin.log() if e.get("name") == "setWatchdog"] == [10.0]
    assert standin.commands()[-2:] == ["speedStop", "stopScript"]
    robot.close()  # a second close is harmless
    with pytest.raises(RuntimeError, match="not connected"):
        robot.send_tray_rates(0.1, 0.0)


@pytest.mark.timeout(30, method="thread")
def test_stop_brings_the_tray_to_rest(standin):
    with URRobot(standin.host, TrayMount.identity(), acceleration=2.0) as robot:
        drive(robot, 0.3, 0.0, 0.3)
        assert np.linalg.norm(standin.state()["speed"]) > 0.2
        assert robot.stop()
        idle(robot, 0.2)  # kicked: the watchdog is not what stops it
        state = standin.state()
        assert state["program_running"] and state["speed"] == [0.0] * 6
        assert pose_still(standin, robot=robot)
        assert robot.status().program_running
        assert standin.commands()[-1] == "speedStop"
        assert robot.send_tray_rates(0.1, 0.0)  # and it can go on


@pytest.mark.timeout(30, method="thread")
def test_watchdog_stops_the_robot_when_coplay_falls_silent(standin):
    with URRobot(standin.host, TrayMount.identity(), acceleration=2.0, timing=LabTiming(watchdog_hz=10.0)) as robot:
        drive(robot, 0.3, 0.0, 0.3)
        time.sleep(0.15)  # silent for more than 1 / 10 Hz
        log = standin.log()
        trip = next(e for e in log if e["event"] == "watchdog")
        last_sent = max(e["t"] for e in log if e.get("name") == "speedL")
        # The stand-in logs times rounded to 0.1 ms: a gap of 100.0x ms can read 0.4512 - 0.3512 < 0.1 in floats.
        assert trip["silent_s"] > 0.1 - LOG_RESOLUTION
        assert 0.1 - LOG_RESOLUTION <= trip["t"] - last_sent < 0.1 + 0.02
        assert pose_still(standin)
        assert standin.state()["speed"] == [0.0] * 6
        assert not robot.status().program_running
        assert robot.send_tray_rates(0.3, 0.0) is False  # the program is stopped: commands are refused


@pytest.mark.timeout(30, method="thread")
@pytest.mark.parametrize("kind, safety_mode", [("protective_stop", 3), ("emergency_stop", 7)])
def test_safety_stop_is_reported_refuses_commands_and_stays(standin, kind, safety_mode):
    with URRobot(standin.host, TrayMount.identity(), acceleration=2.0) as robot:
        drive(robot, 0.3, 0.0, 0.2)
        standin.request(kind)
        time.sleep(0.05)
        status = robot.status()
        assert status.stop_reason == kind and status.safety_mode == safety_mode
        assert (status.protective_stopped, status.emergency_stopped) == (
            kind == "protective_stop",
            kind == "emergency_stop",
        )
        with pytest.raises(RobotStopped) as stopped:
            robot.send_tray_rates(0.3, 0.0)
        assert stopped.value.reason == kind
        assert not robot.stop()  # refused as well
        assert pose_still(standin, 0.3)
        time.sleep(0.3)
        assert robot.status().stop_reason == kind  # never cleared
    assert standin.state()["safety"] == kind
    assert not [e for e in standin.log() if e["event"] == "dashboard" and "unlock" in e["command"]]
    assert standin.commands()[-1] == "speedL"  # nothing went through after the stop


@pytest.mark.timeout(30, method="thread")
def test_connect_refuses_a_robot_that_is_already_stopped(standin):
    standin.protective_stop()
    robot = URRobot(standin.host, TrayMount.identity())
    with pytest.raises(RobotStopped, match="protective_stop"):
        robot.connect()
    assert not robot.connected
    assert standin.state()["safety"] == "protective_stop"


@pytest.mark.timeout(30, method="thread")
@pytest.mark.parametrize("error", [ZeroDivisionError, KeyboardInterrupt])
def test_any_exception_in_the_with_block_stops_the_robot(standin, error):
    with pytest.raises(error):
        with URRobot(standin.host, TrayMount.identity(), acceleration=2.0) as robot:
            drive(robot, 0.3, 0.0, 0.2)
            raise error()
    assert standin.commands()[-3:] == ["speedL", "speedStop", "stopScript"], standin.log()[-6:]
    state = standin.state()
    assert not state["program_running"] and state["speed"] == [0.0] * 6


@pytest.mark.timeout(30, method="thread")
def test_clear_error_when_no_controller_answers():
    t = time.monotonic()
    with pytest.raises(ConnectionError, match=r"127\.254\.254\.254.*29999.*30004"):
        URRobot("127.254.254.254", TrayMount.identity()).connect()  # a loopback address nobody listens on
    assert time.monotonic() - t < 3.0


@pytest.mark.timeout(30, method="thread")
def test_no_controller_is_a_coplay_error_the_cli_reports_in_a_line():
    with pytest.raises(RobotUnreachable) as refused:
        URRobot("127.254.254.254", TrayMount.identity()).connect()
    assert isinstance(refused.value, CoplayError) and isinstance(refused.value, ConnectionError)


@pytest.fixture
def silent_ports():
    """A loopback address whose three controller ports accept connections and then say nothing."""
    host, servers = _listen_somewhere(None)
    accepted = []

    def accept(server):
        while True:
            try:
                accepted.append(server.accept()[0])
            except OSError:
                return

    for server in servers:
        threading.Thread(target=accept, args=(server,), daemon=True).start()
    yield host
    for sock in servers + accepted:
        sock.close()


@pytest.mark.timeout(30, method="thread")
def test_connect_to_ports_that_accept_and_stay_silent_gives_up_within_its_timeout(silent_ports):
    robot = URRobot(silent_ports, TrayMount.identity(), timing=LabTiming(connect_timeout=0.3))
    t = time.monotonic()
    with pytest.raises(ConnectionError, match=r"port 29999 within 0\.3 s"):
        robot.connect()  # ur_rtde itself would wait for the Dashboard's greeting for ever
    assert time.monotonic() - t < 1.5 and not robot.connected


@pytest.mark.timeout(30, method="thread")
def test_standin_honours_the_clients_protective_stop(standin):
    import rtde_control
    import rtde_receive

    receive = rtde_receive.RTDEReceiveInterface(standin.host)
    control = rtde_control.RTDEControlInterface(standin.host)
    try:
        assert control.speedL([0, 0, 0, 0.2, 0, 0], 2.0, 0.0)
        control.triggerProtectiveStop()
        time.sleep(0.05)
        assert receive.isProtectiveStopped() and not receive.isEmergencyStopped()
        assert not control.speedL([0, 0, 0, 0.2, 0, 0], 2.0, 0.0)
        assert standin.state()["speed"] == [0.0] * 6
    finally:
        control.disconnect()
        receive.disconnect()


@pytest.mark.timeout(30, method="thread")
def test_e_series_and_the_plant_hook():
    start = (0.4, -0.1, 0.5, 0.0, 3.0, 0.0)
    plant = functools.partial(IntegratingPlant, start)  # built in the stand-in's process
    with URControllerStandIn(None, plant, controller_version=E_SERIES) as s:
        with URRobot(s.host, TrayMount.identity()) as robot:
            np.testing.assert_allclose(robot.status().tcp_pose, start, atol=1e-12)
            assert robot.send_tray_rates(0.0, 0.0), s.log()[-4:]
        asked = {e["command"] for e in s.log() if e["event"] == "dashboard"}
        assert {"PolyscopeVersion", "get serial number", "is in remote control"} <= asked  # e-Series, not localhost
        assert [e["frequency"] for e in s.log() if e["event"] == "rtde_outputs"] == [500.0, 500.0]


@pytest.mark.timeout(30, method="thread")
def test_a_vanished_controller_raises_and_close_does_not_hang():
    standin = URControllerStandIn(host=None).start()
    try:
        with URRobot(standin.host, TrayMount.identity()) as robot:
            assert robot.send_tray_rates(0.1, 0.0)
            standin.stop()
            time.sleep(0.5)  # ur_rtde notices the closed sockets
            with pytest.raises(RobotLost, match="lost the connection"):
                robot.send_tray_rates(0.1, 0.0)
            with pytest.raises(ConnectionError):
                robot.kick()  # ur_rtde itself would answer True
        t = time.monotonic()
        robot.close()
        assert time.monotonic() - t < 3.0  # disconnect and release, 0.5 s each per interface in ur_rtde
    finally:
        standin.stop()


def test_tilting_through_the_twist_follows_the_hinges_without_yaw():
    """Integrating speedL's angular velocity over a loop of tilts gives Rx(theta) Ry(phi): no yaw builds up."""
    from coplay.physics.tray import tray_rotation

    mount, rotation, dt = TrayMount.identity(), np.eye(3), 1e-3
    times = np.arange(0, 4, dt)
    thetas, phis = 0.1 * np.sin(2 * np.pi * times / 4), 0.1 * (1 - np.cos(2 * np.pi * times / 4))
    for k in range(len(times) - 1):
        rates = (thetas[k + 1] - thetas[k]) / dt, (phis[k + 1] - phis[k]) / dt
        w = mount.tcp_speed(*rates, thetas[k], phis[k])[3:] * dt
        cross = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        rotation = (np.eye(3) + cross + cross @ cross / 2) @ rotation
    np.testing.assert_allclose(rotation, tray_rotation(thetas[-1], phis[-1]), atol=2e-4)


@pytest.mark.timeout(120, method="thread")
def test_no_command_that_is_not_finite_or_is_past_the_limits_reaches_the_controller(standin):
    """The last line of defence, over arbitrary floats: whatever the caller sends, speedL only carries a finite
    twist within the limits; anything else is refused and the robot is told to stop."""
    floats = st.floats(allow_nan=True, allow_infinity=True) | st.floats(-1.2, 1.2)
    refused = []
    # A slow watchdog: hypothesis's own work between examples must not trip it (that is tested elsewhere). At 0.5 Hz
    # it tripped once with the machine 3.5x oversubscribed (a 2 s stall between examples): 10 s leaves room.
    with URRobot(standin.host, ROTATED, acceleration=20.0, timing=LabTiming(watchdog_hz=0.1)) as robot:
        top = robot.limits.max_rate

        @settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
        @given(rates=st.tuples(floats, floats), angles=st.tuples(floats, floats))
        def check(rates, angles):
            within = all(math.isfinite(r) and abs(r) <= top for r in rates) and all(
                math.isfinite(a) and abs(a) <= robot.limits.max_angle + 0.05 for a in angles
            )
            if within:
                assert robot.send_tray_rates(*rates, *angles)
            else:
                with pytest.raises(BadCommand, match="refused"):
                    robot.send_tray_rates(*rates, *angles)
                refused.append(rates + angles)

        check()
        for bad in (100.0, -100.0, math.nan, math.inf):
            assert robot.send_tray_rates(0.2, 0.0)
            with pytest.raises(BadCommand):
                robot.send_tray_rates(bad, 0.0)
            assert standin.commands()[-1] == "speedStop", "a refused command stops the robot"
    assert len(refused) > 20 and standin.commands().count("speedStop") >= len(refused) + 4
    speedls = [e["doubles"][:6] for e in standin.log() if e.get("name") == "speedL"]
    assert speedls, "the valid commands went through"
    twists = np.array(speedls)
    assert np.isfinite(twists).all()
    assert np.linalg.norm(twists[:, 3:], axis=1).max() <= math.sqrt(2) * top + 1e-9


@pytest.mark.timeout(30, method="thread")
def test_the_controller_is_asked_whether_the_pose_is_within_its_safety_limits(standin):
    with URRobot(standin.host, TrayMount.identity()) as robot:
        pose = standin.state()["pose"]
        assert robot.pose_within_safety_limits() is True
        standin.request("pose_unsafe")  # as a safety plane the tray's pose is outside would answer
        assert robot.pose_within_safety_limits() is False
        assert robot.send_tray_rates(0.1, 0.0), "the script is ready for the next command"
    asked = [e for e in standin.log() if e.get("name") == "isPoseWithinSafetyLimits"]
    assert len(asked) == 2 and asked[0]["doubles"][:6] == pytest.approx(pose, abs=1e-9), "about the TCP's pose"


@pytest.mark.timeout(30, method="thread")
def test_a_controller_that_freezes_with_its_sockets_open_is_lost_within_max_silence():
    import os
    import signal

    standin = URControllerStandIn(host=None).start()
    try:
        with URRobot(standin.host, TrayMount.identity(), timing=LabTiming(watchdog_hz=1.0, max_silence=0.25)) as robot:
            assert robot.send_tray_rates(0.1, 0.0)
            os.kill(standin._process.pid, signal.SIGSTOP)  # hung: its sockets open, nothing streamed
            frozen = time.monotonic()
            try:
                with pytest.raises(RobotLost, match="has not changed for"):
                    while time.monotonic() - frozen < 2.0:  # as the real-time loop kicks, every 20 ms
                        robot.kick()  # ur_rtde alone still says it is connected, and answers True
                        time.sleep(0.02)
                assert time.monotonic() - frozen < 0.25 + 0.1, "within max_silence of the last state it sent"
            finally:
                os.kill(standin._process.pid, signal.SIGCONT)
    finally:
        standin.stop()
