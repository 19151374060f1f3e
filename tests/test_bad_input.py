"""Bad input gets a clear ValueError and leaves the trial exactly as it was."""

import numpy as np
import pytest

import coplay
from tests.conftest import rest_state

GOOD = {"tilt_x": np.array([0.3], np.float32), "tilt_y": np.array([-0.5], np.float32)}

BAD_ACTIONS = [
    ({"tilt_x": np.array([np.nan]), "tilt_y": np.zeros(1)}, r"tilt_x.*nan.*finite"),
    ({"tilt_x": np.zeros(1), "tilt_y": np.array([np.inf])}, r"tilt_y.*inf.*finite"),
    ({"tilt_x": np.zeros(1), "tilt_y": np.array([-np.inf])}, r"tilt_y.*-inf"),
    ({"tilt_x": np.zeros(2), "tilt_y": np.zeros(1)}, r"tilt_x.*shape \(1,\).*\(2,\)"),
    ({"tilt_x": np.zeros((1, 1)), "tilt_y": np.zeros(1)}, r"tilt_x.*shape \(1,\).*\(1, 1\)"),
    ({"tilt_x": 0.5, "tilt_y": np.zeros(1)}, r"tilt_x.*shape \(1,\).*\(\)"),
    ({"tilt_x": np.zeros(1)}, r"no action for seat 'tilt_y'"),
    ({"tilt_y": np.zeros(1)}, r"no action for seat 'tilt_x'"),
    ({"tilt_x": np.zeros(1), "tilt_y": np.zeros(1), "tilt_z": np.zeros(1)}, r"unknown seat.*tilt_z"),
    ({"tilt_x": ["left"], "tilt_y": np.zeros(1)}, r"tilt_x.*not numeric"),
    ([0.1, 0.2], r"dict of seat"),
]


@pytest.mark.parametrize("bad, message", BAD_ACTIONS, ids=[m for _, m in BAD_ACTIONS])
def test_bad_action_raises_and_the_trial_continues_unchanged(bad, message):
    reference, probed = coplay.parallel_env(), coplay.parallel_env()
    for env in (reference, probed):
        env.reset(seed=1, options={"start_corner": 1})
        for _ in range(5):
            env.step(GOOD)
    before = probed.state()
    with pytest.raises(ValueError, match=message):
        probed.step(bad)
    np.testing.assert_array_equal(probed.state(), before)
    assert probed.agents == ["tilt_x", "tilt_y"]
    # The next valid step continues the same trial, bit for bit as if nothing happened.
    expected = reference.step(GOOD)
    got = probed.step(GOOD)
    np.testing.assert_array_equal(got[0]["tilt_x"], expected[0]["tilt_x"])
    assert got[4]["tilt_x"]["frame"] == expected[4]["tilt_x"]["frame"] == 6


def test_out_of_range_actions_are_clipped_and_flagged():
    clipped, exact = coplay.parallel_env(), coplay.parallel_env()
    clipped.reset(options={"start_corner": 0})
    exact.reset(options={"start_corner": 0})
    a = clipped.step({"tilt_x": np.array([3.0]), "tilt_y": np.array([-0.2])})
    b = exact.step({"tilt_x": np.array([1.0]), "tilt_y": np.array([-0.2])})
    np.testing.assert_array_equal(a[0]["tilt_x"], b[0]["tilt_x"])
    assert a[4]["tilt_x"]["action_clipped_tilt_x"] and not a[4]["tilt_x"]["action_clipped_tilt_y"]
    assert not b[4]["tilt_x"]["action_clipped_tilt_x"] and not b[4]["tilt_x"]["action_clipped_tilt_y"]
    c = clipped.step({"tilt_x": np.array([0.0]), "tilt_y": np.array([-7.5])})
    assert not c[4]["tilt_y"]["action_clipped_tilt_x"] and c[4]["tilt_y"]["action_clipped_tilt_y"]


@pytest.mark.parametrize(
    "options, message",
    [
        ({"start_corner": 3}, r"start_corner.*\[0, 3\).*3"),
        ({"start_corner": -1}, r"start_corner"),
        ({"start_corner": "1"}, r"start_corner"),
        ({"start_corner": 0, "state": rest_state(0.1, 0.1)}, r"not both"),
        ({"state": [0.0] * 7}, r"8 numbers"),
        ({"state": [np.nan] + [0.0] * 7}, r"finite"),
        ({"state": rest_state(0.24, 0.0)}, r"outside the tray"),
        ({"state": rest_state(-0.1, -0.1)}, r"overlaps the inner wall"),
        ({"state": rest_state(-0.1, 0.1, theta=0.2)}, r"theta = 0.2000 is beyond its limit"),
        ({"state": [-0.1, 0.1, 0, 0, 0, 0, 0, -1.5]}, r"phi_dot = -1.5000 is beyond"),
        ({"state": [-0.1, 0.1, 2.5, 0, 0, 0, 0, 0]}, r"ball speed 2.500 m/s is above"),
        (
            {"state": [-0.1, 0.1, 0, 0, 0.1, 0, 0.5, 0]},
            r"theta = 0.1000 rad turning at 0.5000 rad/s would come to rest",
        ),
    ],
)
def test_bad_reset_options_raise(env, options, message):
    with pytest.raises(ValueError, match=message):
        env.reset(options=options)


def test_a_bad_reset_leaves_a_running_trial_alone(env):
    env.reset(seed=5, options={"start_corner": 2})
    env.step(GOOD)
    before, rng_before = env.state(), env.np_random.bit_generator.state
    for bad in ({"state": rest_state(0.3, 0.0)}, {"start_corner": 7}):
        with pytest.raises(ValueError):
            env.reset(seed=99, options=bad)
    np.testing.assert_array_equal(env.state(), before)
    assert env.np_random.bit_generator.state == rng_before, "a refused reset does not reseed"
    assert env.agents == ["tilt_x", "tilt_y"]
    info = env.step(GOOD)[4]["tilt_x"]
    assert info["start_corner"] == 2 and info["frame"] == 2
    _, infos = env.reset()
    assert infos["tilt_x"]["start_corner"] == 0, "the turn of corners went on from 2"


def test_walls_have_square_ends():
    env = coplay.parallel_env()
    gap = env.config.walls[1][0]  # the goal-side diagonal wall starts at (gap, gap)
    r = env.config.ball_radius
    inward = -1 / np.sqrt(2)  # from the wall's end face toward the centre, along the diagonal
    for distance, fits in ((r + 0.001, True), (r - 0.001, False)):
        x = y = gap + inward * distance
        if fits:
            env.reset(options={"state": rest_state(x, y)})
        else:
            with pytest.raises(ValueError, match="overlaps the inner wall"):
                env.reset(options={"state": rest_state(x, y)})


def test_render_mode_is_checked(env):
    with pytest.raises(ValueError, match="render_mode must be one of"):
        coplay.parallel_env(render_mode="ascii")


def test_bad_configs_raise():
    with pytest.raises(ValueError, match="ball must be one of"):
        coplay.MazeConfig(ball="glass")
    with pytest.raises(ValueError, match="whole number of timesteps"):
        coplay.MazeConfig(timestep=0.003)
    with pytest.raises(ValueError, match="actuation_delay"):
        coplay.MazeConfig(actuation_delay=0.015)
    with pytest.raises(ValueError, match="off the tray"):
        coplay.MazeConfig(goal_position=(0.24, 0.0))
    with pytest.raises(ValueError, match="max_rate must be positive"):
        coplay.TrayLimits(max_rate=0.0)
    with pytest.raises(ValueError, match="max_accel \\* response_time >= max_rate"):
        coplay.TrayLimits(max_accel=1.0)
