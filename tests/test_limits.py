"""The rate governor against the first-order drive it is written for, in closed form."""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from coplay.core.config import TrayLimits
from coplay.physics.limits import safe_rate

LIMITS = TrayLimits()


def lag_path(angle, rate, command, duration, tau, n=400):
    """Angle and rate along a segment of a first-order lag toward ``command``."""
    t = np.linspace(0, duration, n)
    decay = np.exp(-t / tau)
    return angle + command * t + (rate - command) * tau * (1 - decay), command + (rate - command) * decay


def test_random_states_and_commands_never_leave_the_limits():
    rng = np.random.default_rng(0)
    lim, tau = LIMITS, LIMITS.response_time
    worst_angle = worst_accel = 0.0
    for _ in range(5000):
        # Any state from which stopping stays inside the limit (what the governor maintains).
        angle = rng.uniform(-lim.max_angle, lim.max_angle)
        rate = rng.uniform(-lim.max_rate, lim.max_rate)
        if abs(angle + tau * rate) > lim.max_angle:
            continue
        command = rng.uniform(-3, 3)
        duration = rng.choice([0.1, 0.2])
        u = safe_rate(angle, rate, command, duration, lim)
        assert abs(u) <= lim.max_rate
        angles, rates = lag_path(angle, rate, u, duration, tau)
        worst_angle = max(worst_angle, np.abs(angles).max())
        worst_accel = max(worst_accel, abs(u - rate) / tau)
        # A command that breaks no limit is kept as it is: at the segment's end the
        # axis could still stop inside the angle limit.
        stops_inside = abs(angle + tau * rate + command * duration) <= lim.max_angle
        if abs(command) <= lim.max_rate and abs(command - rate) <= lim.max_accel * tau and stops_inside:
            assert u == command
    assert worst_angle <= lim.max_angle + 1e-12
    assert worst_accel <= lim.max_accel + 1e-9


def test_a_command_into_the_limit_comes_to_rest_exactly_at_it():
    lim, tau = LIMITS, LIMITS.response_time
    angle, rate = 0.0, 0.0
    for _ in range(40):
        u = safe_rate(angle, rate, 1.0, 0.2, lim)
        angles, rates = lag_path(angle, rate, u, 0.2, tau)
        angle, rate = angles[-1], rates[-1]
    assert math.isclose(angle, lim.max_angle, abs_tol=1e-9)
    assert abs(rate) < 1e-9


def test_rate_and_acceleration_limits():
    lim = LIMITS
    assert safe_rate(0.0, 0.0, 5.0, 0.01, lim) == lim.max_rate
    assert safe_rate(0.0, 0.0, -5.0, 0.01, lim) == -lim.max_rate
    # A step in command is held to max_accel * response_time away from the current rate.
    slow = TrayLimits(max_accel=10.0, response_time=0.1)  # steps of at most 1 rad/s
    assert math.isclose(safe_rate(0.05, -1.0, 1.0, 0.01, slow), 0.0), "a reversal is cut to a 1 rad/s step"
    slower = TrayLimits(max_accel=4.0, response_time=0.25)
    assert math.isclose(safe_rate(0.05, -0.2, 1.0, 0.01, slower), 0.8)


# -- finite or stop: the governor over arbitrary floats -------------------------------------------------------------

any_float = st.floats(allow_nan=True, allow_infinity=True)


@settings(max_examples=2000, deadline=None)
@given(angle=any_float, rate=any_float, command=any_float, duration=st.sampled_from([0.01, 0.05, 0.2, 0.3]))
def test_whatever_it_is_given_the_governor_answers_a_finite_rate_within_the_rate_limit(angle, rate, command, duration):
    u = safe_rate(angle, rate, command, duration, LIMITS)
    assert math.isfinite(u) and abs(u) <= LIMITS.max_rate
    if not (math.isfinite(angle) and math.isfinite(rate)):
        assert u == 0.0, "an axis in an unknown state is told to stop"
    elif not math.isfinite(command):
        assert u == safe_rate(angle, rate, 0.0, duration, LIMITS), "a non-finite command is a stop"


@settings(max_examples=2000, deadline=None)
@given(
    angle=st.floats(-LIMITS.max_angle, LIMITS.max_angle),
    rate=st.floats(-LIMITS.max_rate, LIMITS.max_rate),
    commands=st.lists(any_float, min_size=1, max_size=8),
)
def test_no_sequence_of_commands_nan_and_inf_included_takes_the_axis_past_its_limit(angle, rate, commands):
    lim, tau = LIMITS, LIMITS.response_time
    assume(abs(angle + tau * rate) <= lim.max_angle)  # a state the governor keeps: it can still stop inside
    for command in commands:
        u = safe_rate(angle, rate, command, 0.2, lim)
        angles, rates = lag_path(angle, rate, u, 0.2, tau)
        assert np.abs(angles).max() <= lim.max_angle + 1e-12, f"command {command!r} passed the limit"
        assert abs(u - rate) <= lim.max_accel * tau + 1e-9, "and no faster than the acceleration limit"
        angle, rate = angles[-1], rates[-1]


@pytest.mark.parametrize("duration", [0.0, -0.2, math.nan, math.inf])
def test_a_duration_that_is_not_a_positive_number_is_refused(duration):
    with pytest.raises(ValueError, match="duration"):
        safe_rate(0.0, 0.0, 0.5, duration, LIMITS)


@settings(max_examples=2000, deadline=None)
@given(
    angle=st.floats(-LIMITS.max_angle, LIMITS.max_angle),
    spread=st.floats(0.0, 0.05),
    rate=st.floats(-LIMITS.max_rate, LIMITS.max_rate),
    command=any_float,
    where=st.floats(0.0, 1.0),
)
def test_an_angle_known_only_within_an_interval_keeps_the_limit_wherever_in_it_the_axis_is(
    angle, spread, rate, command, where
):
    lim, tau = LIMITS, LIMITS.response_time
    high = angle + spread
    assume(abs(high) <= lim.max_angle)
    assume(abs(angle + tau * rate) <= lim.max_angle and abs(high + tau * rate) <= lim.max_angle)
    u = safe_rate(angle, rate, command, 0.2, lim, angle_high=high)
    true_angle = angle + where * spread  # anywhere in the interval
    angles, _ = lag_path(true_angle, rate, u, 0.2, tau)
    assert math.isfinite(u) and np.abs(angles).max() <= lim.max_angle + 1e-12
    assert safe_rate(angle, rate, command, 0.2, lim, angle_high=angle) == safe_rate(angle, rate, command, 0.2, lim)
