"""The lab's governor on an exact tray with no stops (issue 24): both drives it commands, every mocap clock.

``KinematicTray`` integrates the lag and the ramp in closed form, so ``worst`` is the largest angle the tray ever
reached, not a sample: "never past the limit" is checked at every instant, to rounding (``ROUNDING``).
"""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from coplay.core.config import TrayLimits
from coplay.hardware.governor import DriveBand, Governor
from coplay.hardware.real_tray import RealTray
from coplay.hardware.robot import TrayMount, URRobot
from tests.standins.kinematic_lab import (
    KinematicTray,
    Lag,
    LoggingRobot,
    Ramp,
    StampedMocap,
    VirtualClock,
    drive_real_tray,
    issue_24_cases,
)
from tests.standins.sim_lab import identity_calibration

LIMITS = TrayLimits()
LIMIT = LIMITS.max_angle
ROUNDING = 1e-9  # rad: the plant is exact, so this is floating point, not a margin
BAND = DriveBand.of(LIMITS)
DRIVES = {"lag": Lag(LIMITS.response_time), "ramp": Ramp(LIMITS.max_accel)}


# -- the band ---------------------------------------------------------------------------------------------------
@settings(max_examples=200, deadline=None)
@given(
    rate=st.floats(-1, 1),
    steps=st.lists(st.tuples(st.floats(-1, 1), st.floats(0.0, 0.3)), min_size=1, max_size=8),
)
def test_the_lag_and_the_ramp_stay_between_the_bands_fastest_and_slowest_approach(rate, steps):
    """Each drive's rate and angle lie between the band's upper bound (fastest up, slowest down) and its lower."""
    upper = lower = (rate, 0.0)
    drives = {name: (rate, 0.0) for name in DRIVES}
    for command, t in steps:
        upper = _bound(upper, command, t, high=True)
        lower = _bound(lower, command, t, high=False)
        for name, drive in DRIVES.items():
            r, turned = drive.step(drives[name][0], command, t)
            drives[name] = (r, drives[name][1] + turned)
            assert lower[0] - 1e-12 <= r <= upper[0] + 1e-12, f"{name}'s rate outside the band"
            assert lower[1] - 1e-12 <= drives[name][1] <= upper[1] + 1e-12, f"{name}'s angle outside the band"


def _bound(state, command, t, *, high):
    rate, turned = state
    fastest = (command > rate) == high
    r, more = BAND.follow(rate, command, t, fastest)
    return r, turned + more


def test_the_bands_approaches_in_closed_form_match_their_differential_equations():
    for g0 in (0.3, 1.0, 1.7):
        for fastest in (True, False):
            g, t, integral, dt = g0, 0.0, 0.0, 1e-5
            while t < 0.2:  # midpoint steps of dg/dt = -max (or min) of (g / tau, accel)
                speed = (max if fastest else min)(g / LIMITS.response_time, LIMITS.max_accel)
                half = max(g - speed * dt / 2, 0.0)
                speed = (max if fastest else min)(half / LIMITS.response_time, LIMITS.max_accel)
                integral += half * dt
                g, t = max(g - speed * dt, 0.0), t + dt
            assert BAND.gap(g0, t, fastest) == pytest.approx(g, abs=1e-6)
            assert BAND.gap_integral(g0, t, fastest) == pytest.approx(integral, abs=1e-6)
            if g > 1e-3:  # still closing: the time it takes to get there
                assert BAND.time_to_gap(g0, g, fastest) == pytest.approx(t, abs=1e-4)


# -- the governor on its own --------------------------------------------------------------------------------------
finite_or_not = st.floats(allow_nan=True, allow_infinity=True)


@settings(max_examples=200, deadline=None)
@given(
    commands=st.tuples(finite_or_not, finite_or_not),
    angles=st.tuples(finite_or_not, finite_or_not),
    taken=st.tuples(finite_or_not, finite_or_not),
    history=st.lists(st.tuples(st.floats(0.0, 0.3), st.floats(-1, 1), st.floats(-1, 1)), max_size=6),
)
def test_whatever_it_is_given_the_governor_answers_finite_rates_within_the_limits(commands, angles, taken, history):
    governor, now = Governor(LIMITS, 0.01, 2.0), 0.0
    for dt, theta, phi in history:
        now += dt
        governor.record(now, (theta, phi))
    now += 0.01
    rates = governor.cut(commands, angles, taken, now, 0.3)
    assert all(math.isfinite(r) and abs(r) <= LIMITS.max_rate for r in rates)
    if not all(math.isfinite(v) for v in (*angles, *taken)):
        assert rates == (0.0, 0.0), "a state or a time that is not finite is a stop"


def test_a_measurement_older_than_the_commands_kept_is_a_stop():
    governor = Governor(LIMITS, 0.01, 2.0)
    governor.record(5.0, (0.5, 0.5))
    assert governor.cut((0.1, 0.1), (0.0, 0.0), (2.0, 2.9), 5.1, 0.3) == (0.0, 0.0)
    assert governor.cut((0.1, 0.1), (0.0, 0.0), (5.05, 5.1), 5.1, 0.3) == (0.1, 0.1), "a fresh one is not"


def test_commands_forgotten_past_the_horizon_leave_the_drives_rate_unknown_not_settled():
    """Found in review: a command sent 1 ms before the next, forgotten 2 s later, was taken as long since in
    effect, so the lower bound started at its 1 rad/s and the governor let a ramp reach 0.121 rad."""
    tray = KinematicTray(Ramp(), angles=[-0.1, 0.0])
    governor = Governor(LIMITS, command_delay=0.0, horizon=2.0)

    def send(rates, then):
        governor.record(tray.t, rates)
        tray.command(rates)
        tray.advance(then)

    send((1.0, 0.0), 0.001)
    send((0.0, 0.0), 0.0001)
    measured = (tray.angles[0], 0.0)  # at 1.1 ms
    tray.advance(2.0005 - tray.t)
    send((0.0, 0.0), 0.0001)  # forgets the 1 rad/s
    rates = governor.cut((-1.0, 0.0), measured, (0.0011, 0.0011), tray.t, 0.3)
    send(rates, 0.3)
    send((0.0, 0.0), 1.0)
    assert tray.worst <= LIMIT + ROUNDING


# -- RealTray on the exact tray -----------------------------------------------------------------------------------
CLOCKS = {
    "fresh": dict(latency=0.0, assumed_latency=0.0),
    "late": dict(latency=0.15, assumed_latency=0.15),
    "late, arrival only, less than assumed": dict(latency=0.06, assumed_latency=0.15),
    "late, exposure known": dict(latency=0.15, latency_known=True, assumed_latency=0.15),
    "stalled": dict(clock="stalled"),
    "backward": dict(clock="backward"),
}
command = st.one_of(st.floats(-1.0, 1.0), st.sampled_from([-1.0, 1.0, 0.0]), st.floats(-3, 3), finite_or_not)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    drive=st.sampled_from(sorted(DRIVES)),
    delay=st.sampled_from([0.0, 0.005, 0.01]),
    clock=st.sampled_from(sorted(CLOCKS)),
    fault_from=st.integers(5, 60),
    pattern=st.one_of(
        st.lists(st.tuples(command, st.booleans()), min_size=1, max_size=14),
        # sign flips at the hold boundary, every k frames, at any amplitude
        st.builds(
            lambda k, a, n: [((-1.0) ** (i // k) * a, True) for i in range(n)],
            st.integers(1, 4),
            st.floats(0.1, 1.0),
            st.integers(4, 14),
        ),  # fmt: skip
    ),
)
def test_no_command_sequence_takes_either_drive_past_the_limit_with_any_mocap_clock(
    drive, delay, clock, fault_from, pattern
):
    """Commands anything (NaN and inf included), held to the frame's deadline or as late as ``hold_until``
    allows; the drive the lag or the ramp, acting at once or up to ``command_delay`` later; the mocap fresh, late,
    late with its exposure known, or with Motive's time stalled or running back from some frame on."""
    options = {**CLOCKS[clock], "fault_from": fault_from} if clock in ("stalled", "backward") else CLOCKS[clock]
    tray = KinematicTray(DRIVES[drive], delay=delay, angles=[0.06, -0.06])  # near the limits from the start
    time = VirtualClock(tray)
    robot = LoggingRobot(tray)
    real = RealTray(robot, StampedMocap(tray, **options), identity_calibration(), now=time.now, sleep=time.sleep)
    faults, last_start = [], 0.0
    for value, late in [(1.0, False)] * 2 + pattern:
        last_start = time.now()
        result = real.apply(value, -value)
        faults.append(result.fault)
        if late:
            time.sleep(real.hold_until - time.now())
    assert tray.worst <= LIMIT + ROUNDING
    sent = robot.rates_sent()
    assert np.isfinite(sent).all() and np.abs(sent).max() <= LIMITS.max_rate
    assert "limit_exceeded" not in faults, "the tray is never measured past its limit"
    if clock in ("stalled", "backward") and last_start >= fault_from * 0.01:
        assert "bad_measurement" in faults, "a frame that is no newer measurement stops the trial"


@pytest.mark.parametrize("drive", sorted(DRIVES))
@pytest.mark.parametrize("case", sorted(issue_24_cases()))
def test_the_issues_cases_hold_and_say_why(case, drive):
    result = drive_real_tray(drive=DRIVES[drive], **issue_24_cases()[case])
    assert result["worst_rad"] <= LIMIT + ROUNDING and result["sent_finite"]
    if "Motive's time" in case:
        assert set(result["faults"]) == {"bad_measurement"}
    else:
        assert result["faults"] == {}


def test_the_tray_still_uses_its_range():
    """The bound is conservative (a ramp's rise and a lag's stop at once), not a cage: 8 frames of full rate from
    level bring either drive within 3 mrad of the limit."""
    for drive in DRIVES.values():
        result = drive_real_tray(lambda k: 1.0, drive=drive, frames=8)
        assert LIMIT - 3e-3 < result["worst_rad"] <= LIMIT + ROUNDING


def test_a_robot_that_ramps_at_another_acceleration_than_the_governor_bounds_is_refused():
    assert URRobot(mount=TrayMount.identity()).acceleration == LIMITS.max_accel, "URRobot ramps as the governor bounds"
    tray = KinematicTray(Ramp())
    slow = URRobot(mount=TrayMount.identity(), acceleration=0.5)  # not connected: only its settings are read
    with pytest.raises(ValueError, match="ramps at 0.5 rad/s"):
        RealTray(slow, StampedMocap(tray), identity_calibration())
