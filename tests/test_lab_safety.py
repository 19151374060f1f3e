"""Finite or stop: every number on its way to the robot, in simulated time on a tray with no hard stops of its own.

Each test is one defect an independent review found (issue 12): a NaN or inf command, a NaN measurement, late
mocap, a lost controller, a tray that yaws. The plant is ``SimLab(clamped=False)``: nothing but coplay's code keeps
the tray inside its limits, and ``VirtualTime.angles`` holds its angles after every step, so "never past the limit"
is checked at every instant simulated, not only at the frames' ends.
"""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from coplay.core.config import MazeConfig
from coplay.env import MazeEnv
from coplay.hardware.real_tray import RealTray, TrayFault
from coplay.hardware.robot import RobotLost
from coplay.physics.tray import tray_rotation
from tests.standins.sim_lab import BALL, TRAY, DelayedMocap, FakeRobot, SimLab, VirtualTime, identity_calibration

LIMIT = MazeConfig().limits.max_angle
TOLERANCE = 2e-3  # rad: the ball's torque on the servo and the drive's lag inside one 10 ms step


def lab(*, delay=lambda t: 0.0, assumed_latency=0.0, start=(-0.15, 0.15), **tray_options):
    sim = SimLab(start=start, clamped=False)
    time = VirtualTime(sim)
    robot, mocap = FakeRobot(sim), DelayedMocap(sim, time, delay, assumed_latency)
    tray = RealTray(robot, mocap, identity_calibration(), now=time.now, sleep=time.sleep, **tray_options)
    return sim, time, robot, mocap, tray


def sent_rates(robot) -> np.ndarray:
    return np.array([entry[1:] for entry in robot.log if entry[0] == "speed"], dtype=float)


def worst_angle(time) -> float:
    return float(np.abs(np.array(time.angles)).max())


any_float = st.floats(allow_nan=True, allow_infinity=True) | st.floats(-3.0, 3.0)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(commands=st.lists(st.tuples(any_float, any_float), min_size=1, max_size=12))
def test_no_commands_nan_and_inf_included_take_the_tray_past_its_limit(commands):
    sim, time, robot, _, tray = lab()
    for theta_rate, phi_rate in [(1.0, -1.0)] * 3 + commands:  # first towards the limits, then anything
        result = tray.apply(theta_rate, phi_rate)
        finite = all(math.isfinite(c) for c in (theta_rate, phi_rate))
        assert (result.fault == "bad_command") == (not finite)
        if not finite:
            assert robot.log[-1] == ("stop",) and result.events[0]["kind"] == "bad_command"
    rates = sent_rates(robot)
    assert np.isfinite(rates).all() and np.abs(rates).max() <= 1.0
    assert worst_angle(time) <= LIMIT + TOLERANCE


def test_a_nan_command_ends_the_trial_as_bad_command_and_stops_the_tray():
    sim, time, robot, _, tray = lab()
    env = MazeEnv(backend=tray)
    env.reset(options={"start_corner": 0})
    tray.apply(1.0, 1.0)
    result = tray.apply(math.nan, 0.0)  # RealTray.apply is public: the env's own check is not the only way in
    assert result.fault == "bad_command" and "not finite" in result.events[0]["detail"]
    assert robot.log[-1] == ("stop",) and sim.rates == (0.0, 0.0)
    for _ in range(5):
        tray.apply(math.inf, -math.inf)
    assert worst_angle(time) <= LIMIT + TOLERANCE and np.isfinite(sent_rates(robot)).all()


def test_one_nan_ball_sample_ends_the_trial_as_bad_measurement_and_leaves_the_filter_clean():
    sim, time, robot, mocap, tray = lab()
    tray.reset(np.array([-0.15, 0.15, 0, 0, 0, 0, 0, 0]))
    tray.apply(0.2, 0.0)
    time.sleep(0.01)  # a new mocap frame, with the ball's position NaN
    mocap.bad.add(BALL)
    result = tray.apply(0.2, 0.0)
    assert result.fault == "bad_measurement" and "not finite" in result.events[0]["detail"]
    assert np.isfinite(result.state).all() and robot.log[-1] == ("stop",)
    later = tray.apply(0.0, 0.0)  # the next sample is good again: the state is too
    assert later.fault is None and np.isfinite(later.state).all()
    assert np.isfinite(sent_rates(robot)).all()


def test_a_nan_sample_while_resetting_stops_the_tray_and_sends_nothing_but_finite_numbers():
    sim, time, robot, mocap, tray = lab(start=(0.15, -0.15))
    original = time.sleep

    def glitch_once(dt):  # one NaN ball sample two seconds into the reset
        original(dt)
        if 2.0 <= time.now() < 2.0 + dt:
            mocap.bad.add(BALL)

    tray._sleep = glitch_once
    with pytest.raises(TrayFault, match="bad measurement while resetting"):
        tray.reset(np.array([-0.15, 0.15, 0, 0, 0, 0, 0, 0]))
    assert robot.log[-1] == ("stop",) and np.isfinite(sent_rates(robot)).all()


def test_a_ball_that_jumps_faster_than_any_ball_rolls_is_a_bad_measurement():
    sim, time, robot, mocap, tray = lab()
    tray.reset(np.array([-0.15, 0.15, 0, 0, 0, 0, 0, 0]))
    tray.apply(0.0, 0.0)
    sim.tray.data.qpos[2] += 0.2  # 20 cm in one 10 ms mocap frame: 20 m/s (an out-of-order frame, a swapped marker)
    time.sleep(0.01)
    result = tray.apply(0.0, 0.0)
    assert result.fault == "bad_measurement" and "jumps" in result.events[0]["detail"]
    assert abs(result.state[2]) < 1.0, "the jump did not reach the velocity filter"


def bang_bang(tray, frames=60):
    """Full rate one way and the other, switching every 4 frames: the hardest test of the angle limit."""
    for k in range(frames):
        sign = 1.0 if (k // 4) % 2 == 0 else -1.0
        assert tray.apply(sign, -sign).fault is None


def test_mocap_150_ms_late_without_motives_clock_keeps_the_limit_by_assuming_the_worst_delay():
    # natnet stamps a frame with its arrival; without clock_frequency, coplay cannot know it is 150 ms old.
    sim, time, robot, _, tray = lab(delay=lambda t: 0.15, assumed_latency=0.15)
    bang_bang(tray)
    assert worst_angle(time) <= LIMIT + TOLERANCE
    assert worst_angle(time) > LIMIT - 0.01, "and the tray still uses its range"
    # The same run counting the measurement's age from its arrival (as before) goes past the limit.
    sim, time, robot, _, tray = lab(delay=lambda t: 0.15, assumed_latency=0.0, angle_margin=1.0)
    bang_bang(tray)
    assert worst_angle(time) > LIMIT + 0.005


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_fresher_mocap_than_assumed_with_a_reversal_held_late_keeps_the_limit(sign):
    """Motive 5 ms behind, 150 ms assumed, and the session late by the whole hold after some frames. Carrying the
    angle forward from the assumed time alone counts the reversal's last 145 ms twice and went to 0.128 rad on
    this sequence; the rest point bounded over the whole interval of the measurement's age does not."""
    sim, time, robot, _, tray = lab(delay=lambda t: 0.005, assumed_latency=0.15, angle_margin=1.0)
    commands = [1.0] * 5 + [-0.2, -1.0, 0.5, 0.2, 1.0, -0.2]
    late = [False] * 5 + [True, False, False, False, True, False]
    for command, held in zip(commands, late, strict=True):
        assert tray.apply(sign * command, sign * command).fault is None
        if held:
            time.sleep(tray.timing.command_gap)  # the next command comes as late as the governor allows for
    assert worst_angle(time) <= LIMIT + TOLERANCE


def test_mocap_50_to_150_ms_late_keeps_the_limit():
    # A network delay that wanders between 50 and 150 ms (frames still arrive in the order they were taken).
    sim, time, robot, _, tray = lab(delay=lambda t: 0.1 + 0.05 * math.sin(2 * math.pi * t / 1.7), assumed_latency=0.15)
    bang_bang(tray)
    assert worst_angle(time) <= LIMIT + TOLERANCE


def test_a_controller_lost_mid_trial_ends_the_trial_as_robot_lost_and_the_next_reset_says_so():
    sim, time, robot, _, tray = lab()
    env = MazeEnv(backend=tray)
    env.reset(options={"start_corner": 0})
    env.step({"tilt_x": np.array([0.3], np.float32), "tilt_y": np.array([0.3], np.float32)})

    def lost(*args):
        raise RobotLost("lost the connection to the UR controller at 127.0.0.1")

    robot.send_tray_rates = robot.stop = robot.status = lost
    *_, truncated, infos = env.step({"tilt_x": np.array([0.3], np.float32), "tilt_y": np.array([0.3], np.float32)})
    assert truncated["tilt_x"] and infos["tilt_x"]["fault"] and env.truncation_reason == "robot_lost"
    (event,) = infos["tilt_x"]["safety_events"]
    assert event["kind"] == "robot_lost" and "lost the connection" in event["detail"]
    with pytest.raises(TrayFault, match="lost the connection"):
        env.reset(options={"start_corner": 1})


def test_a_tray_that_turns_about_its_normal_is_stopped():
    sim, time, robot, mocap, tray = lab()
    tray.reset(np.array([-0.15, 0.15, 0, 0, 0, 0, 0, 0]))
    poses = sim.poses

    def yawed():  # the mount slipping on the flange: the tray turns 0.08 rad about its own normal
        bodies = poses()
        position, rotation = bodies[TRAY]
        bodies[TRAY] = (position, rotation @ tray_rotation(0.0, 0.0) @ np.array(
            [[math.cos(0.08), -math.sin(0.08), 0], [math.sin(0.08), math.cos(0.08), 0], [0, 0, 1]]))  # fmt: skip
        return bodies

    sim.poses = yawed
    time.sleep(0.1)
    result = tray.apply(0.0, 0.0)
    assert result.fault == "limit_exceeded" and "about its normal" in result.events[0]["detail"]
    assert robot.log[-1] == ("stop",)


def test_pre_flight_jogs_each_axis_and_levels_the_tray_again():
    sim, time, robot, _, tray = lab()
    tray.preflight()
    speeds = sent_rates(robot)
    assert speeds[:, 0].max() > 0 and speeds[:, 1].max() > 0, "each axis was jogged"
    assert np.abs(sim.truth()[4:6]).max() < 2e-3 and robot.log[-1] == ("stop",)


@pytest.mark.parametrize("swap", ["theta sign", "phi sign", "axes"])
def test_pre_flight_refuses_a_mount_whose_signs_or_axes_are_wrong(swap):
    sim, time, robot, _, tray = lab()
    command = sim.command

    def miswired(theta_rate, phi_rate):  # what a wrong TrayMount does to the commanded tilt rates
        if swap == "theta sign":
            theta_rate = -theta_rate
        elif swap == "phi sign":
            phi_rate = -phi_rate
        else:
            theta_rate, phi_rate = phi_rate, theta_rate
        command(theta_rate, phi_rate)

    sim.command = miswired
    with pytest.raises(TrayFault, match="pre-flight: a jog .* the robot mount's signs or axes are wrong"):
        tray.preflight()
    assert robot.log[-1] == ("stop",) and worst_angle(time) < 0.05


def test_pre_flight_refuses_a_pose_outside_the_robots_safety_limits():
    sim, time, robot, _, tray = lab()
    robot.pose_safe = False
    with pytest.raises(TrayFault, match="outside its safety limits"):
        tray.preflight()
    assert sent_rates(robot).size == 0, "nothing moved"


def test_a_reset_that_waits_for_tracking_keeps_feeding_the_watchdog():
    sim, time, robot, mocap, tray = lab()
    calls = []
    for name in ("kick", "send_tray_rates", "stop"):  # every call the controller hears, with its time
        original = getattr(robot, name)
        setattr(robot, name, lambda *args, _original=original: (calls.append(time.now()), _original(*args))[1])
    mocap.lost.add(BALL)  # a hand placing the ball as the reset begins
    sleep = time.sleep

    def sleep_then_find_the_ball(dt):
        sleep(dt)
        if time.now() > 1.0:
            mocap.lost.discard(BALL)

    tray._sleep = sleep_then_find_the_ball
    tray.reset(np.array([-0.15, 0.15, 0, 0, 0, 0, 0, 0]))
    assert calls[0] < 0.06 and np.diff(calls).max() <= 0.05 + 1e-9, "never silent longer than 50 ms"


def test_a_reset_plans_again_when_the_ball_rolls_across_the_diagonal_on_its_own():
    """The tray stays at the tilt a trial ended at, so the ball may still roll as the reset begins: one that
    crosses the diagonal through the opening after the route was planned is routed back, not pushed into a wall."""
    sim, time, robot, mocap, tray = lab(start=(-0.03, 0.03))  # in the start triangle, at the opening
    sim.tray.data.qpos[:2] = (0.1, 0.1)  # left tilted to roll it into the goal triangle: +phi to +x, +theta to -y
    time.sleep(0.3)
    corner = np.array([*MazeConfig().starts[1], 0, 0, 0, 0, 0, 0])  # a start corner, back across the diagonal
    tray.reset(corner)
    assert np.hypot(*(sim.truth()[:2] - corner[:2])) < 0.03
