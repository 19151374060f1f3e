"""The axis drive, stated once (``coplay.physics.drive``): its step response against the closed form and against
MuJoCo's servo, and the simulated governor, the lab's governor and fit-sim's replay all moving by it."""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from coplay.analysis.fit_sim.drive import drive_limits, replay_drive
from coplay.analysis.fit_sim.recordings import TrialData
from coplay.core.config import MazeConfig, TrayLimits
from coplay.hardware.governor import Governor
from coplay.physics.drive import lag, limit_command, rest_angle, servo_decay
from coplay.physics.limits import safe_rate
from coplay.physics.mujoco_tray import MujocoTray
from coplay.physics.tray import PHI, PHI_DOT, THETA, THETA_DOT

LIMITS = TrayLimits()
TAU = LIMITS.response_time


def implicit_steps(angle, rate, command, steps, tau, h):
    """The oracle: MuJoCo's implicit step of dv/dt = (u - v) / tau, one step at a time (then the angle by h v)."""
    for _ in range(steps):
        rate = (tau * rate + h * command) / (tau + h)
        angle = angle + h * rate
    return angle, rate


# -- the lag ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("u", [0.3, -1.0])
def test_the_step_response_in_continuous_time_is_the_closed_form(u):
    """From rest, a step to ``u``: rate u (1 - exp(-t / tau)), angle u (t - tau (1 - exp(-t / tau)))."""
    for t in (0.01, 0.05, 0.2, 1.0):
        decay = math.exp(-t / TAU)
        angle, rate = lag(0.0, 0.0, u, t, TAU, decay)
        assert rate == pytest.approx(u * (1 - math.exp(-t / TAU)), rel=1e-12)
        assert angle == pytest.approx(u * (t - TAU * (1 - math.exp(-t / TAU))), rel=1e-12)


def test_mujocos_steps_tend_to_the_continuous_step_response_as_the_step_shrinks():
    t, u = 0.2, 0.3
    errors = []
    for h in (1e-2, 1e-3, 1e-4):
        angle, rate = lag(0.0, 0.0, u, t, TAU, servo_decay(round(t / h), TAU, h))
        errors.append(abs(rate - u * (1 - math.exp(-t / TAU))))
        assert angle == pytest.approx(u * (t - TAU * (1 - math.exp(-t / TAU))), abs=3 * h * u)
    assert errors[0] > 9 * errors[1] > 81 * errors[2] > 0, f"implicit Euler converges at first order: {errors}"


@settings(max_examples=300, deadline=None)
@given(
    angle=st.floats(-0.1, 0.1),
    rate=st.floats(-1, 1),
    command=st.floats(-1, 1),
    steps=st.integers(0, 60),
    tau=st.floats(0.005, 0.5),
    h=st.sampled_from([1e-3, 2e-3, 1e-2]),
)
def test_the_lag_through_mujocos_steps_is_the_implicit_step_repeated(angle, rate, command, steps, tau, h):
    want_angle, want_rate = implicit_steps(angle, rate, command, steps, tau, h)
    got_angle, got_rate = lag(angle, rate, command, h * steps, tau, servo_decay(steps, tau, h))
    assert got_rate == pytest.approx(want_rate, abs=1e-12)
    assert got_angle == pytest.approx(want_angle, abs=1e-12)
    # The rest point moves by exactly command x duration: what the governor's angle limit rests on.
    assert rest_angle(got_angle, got_rate, tau) == pytest.approx(
        rest_angle(angle, rate, tau) + command * h * steps, abs=1e-12
    )


def test_the_lag_samples_arrays_as_it_does_floats():
    steps = np.array([0.0, 1.0, 2.5, 20.0])
    angles, rates = lag(np.full(4, 0.02), np.full(4, -0.4), np.full(4, 0.6), 0.01 * steps, TAU,
                        servo_decay(steps, TAU, 0.01))  # fmt: skip
    for k, j in enumerate(steps):
        one = lag(0.02, -0.4, 0.6, 0.01 * float(j), TAU, servo_decay(float(j), TAU, 0.01))
        assert (angles[k], rates[k]) == pytest.approx(one, rel=1e-15, abs=1e-18)


def test_mujocos_servo_is_the_lag_through_its_steps():
    """MujocoTray's axes, frame after frame, against the lag through its 20 implicit steps (the ball's torque on the
    heavy armature moves them by under 1e-6 a frame); the continuous-time lag is a different discretisation."""
    tray = MujocoTray()
    config = tray.config
    n, h = config.steps_per_frame, config.timestep
    s = tray.reset(np.array([-0.15, 0.15, 0.0, 0.0, -0.05, 0.03, 0.0, 0.0]))
    rng = np.random.default_rng(0)
    worst = continuous = 0.0
    for _ in range(30):
        result = tray.apply(*rng.uniform(-0.4, 0.4, 2))
        for axis, (a, r) in enumerate(((THETA, THETA_DOT), (PHI, PHI_DOT))):
            u = result.applied[axis]
            angle, rate = lag(s[a], s[r], u, n * h, TAU, servo_decay(n, TAU, h))
            worst = max(worst, abs(result.state[a] - angle), abs(result.state[r] - rate))
            _, exact = lag(s[a], s[r], u, n * h, TAU, math.exp(-n * h / TAU))
            continuous = max(continuous, abs(result.state[r] - exact))
        s = result.state
    assert worst < 1e-6
    assert continuous > 1e-3


# -- the limits -------------------------------------------------------------------------------------------------
@settings(max_examples=500, deadline=None)
@given(command=st.floats(-5, 5), rate=st.floats(-1, 1), accel=st.floats(4.0, 40.0), tau=st.floats(0.01, 0.3))
def test_a_command_is_the_nearest_within_the_rate_and_acceleration_limits(command, rate, accel, tau):
    assume(accel * tau >= 1.0)  # TrayLimits' rule: a step of max_rate at least
    limits = TrayLimits(max_accel=accel, response_time=tau)
    step = limits.max_accel * limits.response_time
    u = limit_command(command, rate, limits)
    low, high = max(-limits.max_rate, rate - step), min(limits.max_rate, rate + step)
    assert low <= u <= high
    assert u == min(max(command, low), high), "the nearest admissible command: the command itself if admissible"


def test_the_rate_limit_wins_from_a_rate_beyond_it():
    limits = TrayLimits(max_accel=10.0, response_time=0.1)  # steps of at most 1 rad/s
    assert limit_command(-1.0, 2.5, limits) == 1.0
    assert limit_command(1.0, -2.5, limits) == -1.0
    assert limit_command(1.0, -1.0, limits) == 0.0, "a reversal is cut to one step"


# -- the three that use it ----------------------------------------------------------------------------------------
COMMANDS = [-3.0, -1.0, -0.55, -0.2, 0.0, 0.35, 0.8, 1.0, 2.0]
LASTS = [-1.0, -0.6, 0.0, 0.4, 1.0]


@pytest.mark.parametrize("limits", [LIMITS, TrayLimits(max_accel=10.0, response_time=0.1)])
def test_both_governors_cut_a_command_by_the_drives_limits_where_the_angle_allows_it(limits):
    """Level and with room to spare (the rest point at most 0.1 x 1 + 1 x 0.001 rad from level), the simulated
    governor and the lab's answer ``limit_command``: from the drive's rate, and from the rate last sent."""
    limits = TrayLimits(max_angle=0.5, max_accel=limits.max_accel, response_time=limits.response_time)
    for last in LASTS:
        for command in COMMANDS:
            wanted = limit_command(command, last, limits)
            assert safe_rate(0.0, last, command, 0.001, limits) == wanted
            governor = Governor(limits, command_delay=0.0, horizon=2.0)
            governor.record(0.0, (last, -last))
            assert governor.cut((command, -command), (0.0, 0.0), (10.0, 10.0), 10.0, 0.001) == (
                wanted,
                limit_command(-command, -last, limits),
            )


def test_fit_sims_replay_moves_by_the_lag_and_the_simulated_governor():
    """replay_drive, a frame at a time, is the lag through the frame's steps from where the frame began, with the
    command the simulated governor gives there; and, step by step, MuJoCo's implicit step."""
    config = MazeConfig()
    n, h = config.steps_per_frame, config.timestep
    rng = np.random.default_rng(3)
    commands = rng.uniform(-1.5, 1.5, (25, 2))
    states = np.zeros((26, 8))
    states[0, [THETA, PHI, THETA_DOT, PHI_DOT]] = (0.02, -0.03, 0.2, -0.1)
    trial = TrialData("synthetic", 0, commands, states, np.zeros(25))
    replay = replay_drive(trial, config, TAU, 0.0)
    for axis, (a, r) in enumerate(((THETA, THETA_DOT), (PHI, PHI_DOT))):
        angle, rate = states[0, a], states[0, r]
        for k in range(25):
            u = safe_rate(angle, rate, commands[k, axis], n * h, drive_limits(config.limits, TAU))
            assert replay.control[k * n : (k + 1) * n, axis] == pytest.approx(np.full(n, u), abs=1e-15)
            stepped = implicit_steps(angle, rate, u, n, TAU, h)
            angle, rate = lag(angle, rate, u, n * h, TAU, servo_decay(n, TAU, h))
            assert (replay.step_angle[(k + 1) * n, axis], replay.step_rate[(k + 1) * n, axis]) == pytest.approx(
                (angle, rate), abs=1e-15
            )
            assert (angle, rate) == pytest.approx(stepped, abs=1e-12)
        assert abs(replay.step_angle[:, axis]).max() <= config.limits.max_angle + 1e-12
