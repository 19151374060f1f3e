"""Sensor noise and dropped frames: the seats see the ball as motion capture reports it; the physics is untouched."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from coplay import MazeConfig, MazeEnv
from coplay.core.errors import ConfigError
from coplay.physics.tray import THETA
from tests.test_vector_env import play_both

NOISY = MazeConfig(sensor_position_noise=0.003, sensor_velocity_noise=0.02, sensor_dropout=0.2)


def play(config: MazeConfig, frames: int = 60, seed: int = 3) -> tuple[list, list]:
    """Observations and rewards of one env under a fixed open-loop action sequence."""
    env = MazeEnv(config)
    obs, _ = env.reset(seed=seed)
    actions = np.random.default_rng(0).uniform(-1, 1, (frames, 2))
    seen, rewards = [obs["tilt_x"]], []
    for a in actions:
        if not env.agents:
            break
        obs, reward, *_ = env.step({"tilt_x": a[:1], "tilt_y": a[1:]})
        seen.append(obs["tilt_x"])
        rewards.append(reward["tilt_x"])
    return seen, rewards


def test_the_seats_see_noise_but_the_ball_moves_as_without_it():
    exact, exact_rewards = play(MazeConfig())
    noisy, noisy_rewards = play(NOISY)
    assert exact_rewards == noisy_rewards  # the same physics, the same outcome
    error = np.array(noisy) - np.array(exact)
    fresh = [i for i in range(1, len(noisy)) if not np.array_equal(noisy[i][:4], noisy[i - 1][:4])]
    assert 0.001 < np.std(error[fresh, :2]) < 0.006  # about the 3 mm asked for
    assert np.array_equal(error[:, THETA:], np.zeros_like(error[:, THETA:]))  # the tray's angles and rates are exact


def test_a_dropped_frame_repeats_the_last_ball_reading_and_a_seed_repeats_the_noise():
    seen, _ = play(NOISY)
    repeats = sum(np.array_equal(seen[i][:4], seen[i - 1][:4]) for i in range(1, len(seen)))
    assert 0.05 * (len(seen) - 1) < repeats < 0.4 * (len(seen) - 1)  # about 1 frame in 5 was lost
    again, _ = play(NOISY)
    assert all(np.array_equal(a, b) for a, b in zip(seen, again, strict=True))
    other, _ = play(NOISY, seed=4)
    assert not np.array_equal(seen[1], other[1])


def test_noisy_observations_stay_in_the_observation_space():
    config = MazeConfig(sensor_position_noise=0.5, sensor_velocity_noise=10.0)
    env = MazeEnv(config)
    space = env.observation_space("tilt_x")
    seen, _ = play(config)
    assert all(space.contains(o) for o in seen)


def test_noisy_worlds_in_the_vector_env_play_what_maze_envs_play():
    successes, ends = play_both([NOISY, MazeConfig(sensor_dropout=0.5)], 220, threads=2)
    assert ends >= 1


@given(
    name=st.sampled_from(["sensor_position_noise", "sensor_velocity_noise", "sensor_dropout"]),
    value=st.one_of(st.sampled_from([math.nan, math.inf, -math.inf, -1e-9, 1.0]), st.floats(max_value=-1e-12)),
)
def test_a_sensor_number_that_is_not_a_finite_spread_or_probability_is_refused(name, value):
    if name != "sensor_dropout" and value == 1.0:
        return  # a 1 m spread is silly but allowed
    with pytest.raises(ConfigError, match=name):
        MazeConfig(**{name: value})
