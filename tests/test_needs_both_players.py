"""The game is collaborative: one competent seat alone rarely reaches the goal, two do."""

import numpy as np
import pytest

import coplay
from coplay.play import run_trials
from partners import WaypointController, Zero

TRIALS = 30  # ten from each of the three start corners


def success_rate(env, partners):
    results = run_trials(env, partners, TRIALS, seed=1)
    assert sorted({r.start_corner for r in results}) == [0, 1, 2]
    return np.mean([r.success for r in results]), results


@pytest.mark.parametrize("solo", ["tilt_x", "tilt_y"])
def test_one_seat_alone_rarely_reaches_the_goal(solo):
    env = coplay.parallel_env()
    other = "tilt_y" if solo == "tilt_x" else "tilt_x"
    rate, _ = success_rate(env, {solo: WaypointController(env.config, noise=0.1), other: Zero()})
    # Measured with these seeds: 0/30 for either seat alone (30/30 together).
    assert rate <= 0.1


def test_two_seats_together_reach_it():
    env = coplay.parallel_env()
    rate, results = success_rate(
        env, {"tilt_x": WaypointController(env.config, noise=0.1), "tilt_y": WaypointController(env.config, noise=0.1)}
    )
    assert rate >= 0.9
    assert np.mean([r.score for r in results]) > 100
