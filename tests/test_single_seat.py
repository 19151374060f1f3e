"""SingleSeatEnv: one seat as a Gymnasium env, for single-agent libraries."""

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import coplay
from partners import Random, ScriptedHuman, Zero


@pytest.mark.parametrize("seat", ["tilt_x", "tilt_y"])
def test_passes_gymnasiums_env_checker(seat):
    env = coplay.SingleSeatEnv(ScriptedHuman("intermediate"), seat=seat, render_mode="rgb_array", render_size=64)
    check_env(env, skip_render_check=False)
    env.close()


def test_the_partner_plays_the_other_seat_and_is_seeded_by_reset():
    runs = []
    for _ in range(2):
        env = coplay.SingleSeatEnv(Random(), seat="tilt_x")
        obs, info = env.reset(seed=5)
        path = [obs]
        while True:
            obs, reward, terminated, truncated, info = env.step(np.zeros(1, np.float32))
            path.append(obs)
            if terminated or truncated:
                break
        runs.append(np.array(path))
    assert np.array_equal(runs[0], runs[1]), "a seeded reset repeats the partner too"
    assert np.abs(runs[0][:, 5]).max() > 0.01, "the partner moved phi"
    assert np.abs(runs[0][:, 4]).max() < 1e-4, "the agent held theta still (but for the servo's creep)"


def test_an_expert_partner_and_a_scripted_agent_win_together():
    env = coplay.SingleSeatEnv(ScriptedHuman("expert"), seat="tilt_x")
    agent = ScriptedHuman("expert")
    wins = 0
    for trial in range(6):
        obs, _ = env.reset(seed=trial)
        agent.reset("tilt_x", seed=trial)
        done = False
        while not done:
            obs, reward, terminated, truncated, info = env.step(agent.act(obs))
            done = terminated or truncated
        wins += info["success"]
    assert wins >= 5
    alone = coplay.SingleSeatEnv(Zero(), seat="tilt_x")
    obs, _ = alone.reset(seed=0)
    agent.reset("tilt_x", seed=0)
    for _ in range(200):
        obs, reward, terminated, truncated, info = alone.step(agent.act(obs))
        if terminated or truncated:
            break
    assert truncated and not info["success"]


def test_bad_use_is_reported():
    with pytest.raises(ValueError, match="unknown seat"):
        coplay.SingleSeatEnv(Zero(), seat="tilt_q")
    with pytest.raises(TypeError, match="must have reset"):
        coplay.SingleSeatEnv(object())
    env = coplay.SingleSeatEnv(Zero())
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(1, np.float32))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="tilt_x.*finite"):
        env.step(np.array([np.nan], np.float32))


def test_every_task_is_a_gymnasium_env_with_a_spec_and_a_vector_entry_point():
    import warnings

    import gymnasium

    for task_id in coplay.TASKS:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # Gymnasium's checker warns about an env without a spec
            env = gymnasium.make(f"coplay/{task_id}", partner="zero", seat="tilt_y")
            check_env(env.unwrapped, skip_render_check=True)  # its render modes are checked above, without a spec
        assert env.spec.id == f"coplay/{task_id}" and env.unwrapped.seat == "tilt_y"
        assert env.unwrapped.maze.config == coplay.TASKS[task_id].config, "the task's own maze"
        assert isinstance(env.unwrapped.partner, Zero)
        env.close()
    envs = gymnasium.make_vec("coplay/maze-paper-v1", num_envs=3, vectorization_mode="vector_entry_point")
    observations, _ = envs.reset(seed=0)
    assert observations.shape == (3, 8) and envs.num_envs == 3
    envs.close()
