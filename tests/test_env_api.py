"""The PettingZoo contract and the game's rules."""

import os

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, render_test
from pettingzoo.utils.conversions import parallel_to_aec

import coplay
from coplay.env import MazeEnv
from tests.conftest import play_actions, rest_state


def test_parallel_api(env):
    parallel_api_test(env, num_cycles=1000)


def test_seats_spaces_and_metadata(env):
    assert env.possible_agents == ["tilt_x", "tilt_y"]
    for seat in env.possible_agents:
        assert env.observation_space(seat) is env.observation_space(seat)
        assert env.action_space(seat) is env.action_space(seat)
        assert env.observation_space(seat).shape == (8,) and env.observation_space(seat).dtype == np.float32
        assert env.action_space(seat).shape == (1,)
        assert env.action_space(seat).low[0] == -1 and env.action_space(seat).high[0] == 1
    for key in ("name", "render_modes", "render_fps", "is_parallelizable"):
        assert key in env.metadata
    with pytest.raises(ValueError, match="unknown seat 'tilt_z'"):
        env.observation_space("tilt_z")


def test_observations_stay_inside_the_box_under_violent_play(env):
    rng = np.random.default_rng(0)
    space = env.observation_space("tilt_x")
    seen = []
    held = np.ones(2)
    for _ in range(6):
        obs, _ = env.reset()
        while env.agents:
            # Bang-bang commands held for a few frames drive the ball and tray hardest.
            if rng.random() < 0.4:
                held = rng.choice([-1.0, 1.0], size=2)
            obs, *_ = env.step({"tilt_x": held[:1].astype(np.float32), "tilt_y": held[1:].astype(np.float32)})
            assert obs["tilt_x"].dtype == np.float32
            assert space.contains(obs["tilt_x"]), obs["tilt_x"]
            seen.append(obs["tilt_x"])
    seen = np.array(seen)
    # The play really was violent: the tray hit its limits and the ball moved fast.
    assert np.abs(seen[:, 4]).max() > 0.099
    assert np.hypot(seen[:, 2], seen[:, 3]).max() > 0.3


def test_whole_trials_are_bit_identical_for_the_same_seed_and_actions():
    rng = np.random.default_rng(7)
    actions = rng.uniform(-1, 1, size=(3, 200, 2))
    runs = []
    for _ in range(2):
        env = coplay.parallel_env()
        runs.append([play_actions(env, actions[t], seed=11 if t == 0 else None) for t in range(3)])
        env.close()
    for a, b in zip(runs[0], runs[1], strict=True):
        assert a.shape == b.shape and a.shape[0] > 100
        assert np.array_equal(a, b)


def test_a_seed_gives_the_same_trial_on_a_used_env():
    fresh, used = coplay.parallel_env(), coplay.parallel_env()
    rng = np.random.default_rng(2)
    play_actions(used, rng.uniform(-1, 1, size=(50, 2)))  # used: its turn of corners has moved on
    actions = rng.uniform(-1, 1, size=(80, 2))
    assert np.array_equal(play_actions(fresh, actions, seed=3), play_actions(used, actions, seed=3))


def test_observations_are_the_callers_to_keep(env):
    obs, _ = env.reset()
    obs["tilt_x"][:] = 123.0
    assert env.state()[0] != 123.0
    obs, *_ = env.step({"tilt_x": np.zeros(1), "tilt_y": np.zeros(1)})
    obs["tilt_x"][:] = 123.0
    assert env.state()[0] != 123.0 and obs["tilt_y"][0] != 123.0


def test_history_does_not_leak_into_a_reset(env):
    rng = np.random.default_rng(3)
    actions = rng.uniform(-1, 1, size=(60, 2))
    first = play_actions(env, actions, options={"start_corner": 1})
    play_actions(env, rng.uniform(-1, 1, size=(37, 2)))  # some other trial in between
    again = play_actions(env, actions, options={"start_corner": 1})
    assert np.array_equal(first, again)


def test_starts_alternate_over_the_three_corners(env):
    corners = []
    for _ in range(4):
        obs, infos = env.reset()
        corners.append(infos["tilt_x"]["start_corner"])
        x, y = obs["tilt_x"][:2]
        assert y > x, "a start is on the start side of the diagonal (y > x)"
        assert np.all(obs["tilt_x"][2:] == 0)
    assert corners == [0, 1, 2, 0]
    _, infos = env.reset(options={"start_corner": 2})
    assert infos["tilt_y"]["start_corner"] == 2
    _, infos = env.reset()
    assert infos["tilt_y"]["start_corner"] == 0, "the turn continues after a chosen corner"


def test_reset_to_an_exact_state(env):
    state = [0.05, 0.1, 0.2, -0.1, 0.03, -0.02, 0.1, -0.2]
    obs, infos = env.reset(options={"state": state})
    np.testing.assert_allclose(obs["tilt_x"], state, atol=1e-6)
    np.testing.assert_array_equal(env.state(), obs["tilt_x"])
    assert infos["tilt_x"]["start_corner"] == -1


def test_reward_termination_truncation_and_score(env):
    # Holding still from a corner never reaches the goal: 200 frames of -1, then truncation.
    env.reset(options={"start_corner": 0})
    frames = 0
    while env.agents:
        obs, rew, term, trunc, info = env.step({"tilt_x": np.zeros(1), "tilt_y": np.zeros(1)})
        frames += 1
        assert rew == {"tilt_x": -1.0, "tilt_y": -1.0}
        assert not any(term.values())
        assert all(trunc.values()) == (frames == 200)
        assert info["tilt_x"]["frame"] == frames and info["tilt_x"]["score"] == 0
    assert frames == 200 and env.agents == []
    with pytest.raises(RuntimeError, match="call reset"):
        env.step({"tilt_x": np.zeros(1), "tilt_y": np.zeros(1)})

    # A ball at rest over the hole ends the trial at once, for both seats, with +10.
    gx, gy = env.config.goal_position
    env.reset(options={"state": rest_state(gx, gy)})
    obs, rew, term, trunc, info = env.step({"tilt_x": np.zeros(1), "tilt_y": np.zeros(1)})
    assert rew == {"tilt_x": 10.0, "tilt_y": 10.0}
    assert term == {"tilt_x": True, "tilt_y": True} and trunc == {"tilt_x": False, "tilt_y": False}
    assert info["tilt_x"]["success"] and info["tilt_x"]["score"] == 199
    assert env.agents == []


def test_score_counts_the_frames_used():
    env = coplay.parallel_env()
    gx, gy = env.config.goal_position
    # Start 6 cm west of the goal, tilt the ball east, count frames until it drops in.
    env.reset(options={"state": rest_state(gx - 0.06, gy)})
    frames = 0
    while env.agents:
        obs, rew, term, trunc, info = env.step({"tilt_x": np.zeros(1), "tilt_y": np.full(1, 0.2)})
        frames += 1
    assert info["tilt_y"]["success"], "tilting east rolls the ball into the hole"
    assert info["tilt_y"]["score"] == 200 - frames and 1 < frames < 20


def test_presets_by_name():
    assert coplay.parallel_env(preset="latency").config.actuation_delay == pytest.approx(0.3)
    assert coplay.parallel_env(preset="solid-ball").config.ball == "solid"
    authors = coplay.parallel_env(preset="authors").config
    assert authors.capture_radius == 0.01 and authors.human_gain == 5.0
    assert coplay.parallel_env().config == coplay.MazeConfig()
    with pytest.raises(ValueError, match="unknown preset 'fast'"):
        coplay.parallel_env(preset="fast")
    with pytest.raises(ValueError, match="either config or preset"):
        MazeEnv(config=coplay.MazeConfig(), preset="paper")


def _headless_aec(render_mode=None):
    env = coplay.parallel_env(render_mode=render_mode, render_size=96)
    env.metadata = {**env.metadata, "render_modes": ["rgb_array"]}  # "human" needs a display
    return parallel_to_aec(env)


def test_render_test_passes_for_headless_modes():
    render_test(_headless_aec)


def test_rgb_array_shows_the_ball_where_it_is():
    env = coplay.parallel_env(render_mode="rgb_array", render_size=200)
    pictures = []
    for x in (-0.15, 0.15):
        env.reset(options={"state": rest_state(x, 0.15 if x < 0 else -0.2)})
        pictures.append(env.render().astype(int))
    assert pictures[0].shape == (200, 200, 3)
    # The ball is light blue: find its centre in each picture and check it moved right and down.
    centres = []
    for pic in pictures:
        blue = (pic[..., 2] > pic[..., 0] + 40) & (pic[..., 2] > 150)
        rows, cols = np.nonzero(blue)
        assert len(rows) > 50
        centres.append((cols.mean(), rows.mean()))
    assert centres[1][0] > centres[0][0] + 50  # +x is to the right
    assert centres[1][1] > centres[0][1] + 50  # +y is up, so lower y is further down the image
    env.close()


@pytest.mark.skipif(bool(os.environ.get("DISPLAY")), reason="checks the headless message")
def test_human_mode_without_a_display_says_so():
    env = coplay.parallel_env(render_mode="human")  # constructing is fine headless
    env.reset()
    with pytest.raises(RuntimeError, match="needs a display"):
        env.render()
    env.close()
