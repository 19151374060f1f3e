"""TorchRL's stock PettingZooWrapper takes coplay's env as it is (issue 16): specs, infos and trials.

No coplay adapter sits between them: ``PettingZooWrapper(coplay.parallel_env(), group_map=ONE_GROUP_PER_AGENT,
categorical_actions=False)`` must pass ``check_env_specs``, carry every info of ``MazeEnv`` as a number, and
play the trial that ``MazeEnv`` plays with the same seed and actions, frame by frame.
"""

import numpy as np
import pytest
import torch
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.envs.utils import MarlGroupMapType, check_env_specs, step_mdp

import coplay
from partners import make_partner

SEATS = ("tilt_x", "tilt_y")
SEED = 11
ENVS = {"paper": coplay.parallel_env, "maze-sensor-noise-v1": lambda: coplay.make_env("maze-sensor-noise-v1")}


def wrap(env):
    return PettingZooWrapper(env, group_map=MarlGroupMapType.ONE_GROUP_PER_AGENT, categorical_actions=False)


def direct_trial(env, seed, shove_at=5):
    """Two scripted experts play one trial in ``env`` itself; tilt_x is shoved to 1.5 (clipped) at one frame.

    Returns the actions sent and what the env returned after each: observations, rewards, ends and infos.
    """
    players = {seat: make_partner("scripted:expert", seat=seat) for seat in SEATS}
    obs, infos = env.reset(seed=seed)
    for seat, player in players.items():
        player.reset(seat, seed=seed)
    frames = [{"obs": obs, "infos": infos}]
    while env.agents:
        actions = {seat: np.asarray(players[seat].act(obs[seat]), dtype=np.float32).reshape(1) for seat in SEATS}
        if len(frames) == shove_at:
            actions["tilt_x"] = np.array([1.5], dtype=np.float32)
        obs, rewards, terminations, truncations, infos = env.step(actions)
        frames.append({"actions": actions, "obs": obs, "rewards": rewards, "terminated": terminations,
                       "truncated": truncations, "infos": infos})  # fmt: skip
    return frames


@pytest.mark.parametrize("name", ENVS)
def test_the_plain_wrapper_passes_check_env_specs(name):
    env = wrap(ENVS[name]())
    check_env_specs(env)
    assert env.group_map == {"tilt_x": ["tilt_x"], "tilt_y": ["tilt_y"]}
    td = env.reset(seed=SEED)
    info_keys = set(coplay.MazeEnv().reset(seed=SEED)[1]["tilt_x"])
    for seat in SEATS:
        assert env.full_observation_spec[seat, "observation"].shape == (1, 8)
        assert env.full_action_spec[seat, "action"].shape == (1, 1)
        assert set(td[seat, "info"].keys()) == info_keys, "every info of MazeEnv, and only those"
        for key in info_keys:
            value = td[seat, "info", key]
            assert value.shape == (1,) and (value.dtype.is_floating_point or value.dtype == torch.bool), key
    assert float(td["tilt_x", "info", "start_corner"]) == 0 and float(td["tilt_x", "info", "frame"]) == 0


@pytest.mark.parametrize("name", ENVS)
def test_a_wrapped_trial_is_the_trial_mazeenv_plays(name):
    frames = direct_trial(ENVS[name](), SEED)
    last = frames[-1]["infos"]["tilt_x"]
    assert last["success"] and frames[-1]["terminated"]["tilt_x"], "the experts reach the goal: the test needs that"
    assert any(f["infos"]["tilt_x"]["action_clipped_tilt_x"] for f in frames[1:]), "the shove is clipped"
    assert any(f["infos"]["tilt_x"]["rate_limited_tilt_x"] for f in frames[1:]), "the drive limits cut a command"

    env = wrap(ENVS[name]())
    td = env.reset(seed=SEED)
    for seat in SEATS:
        np.testing.assert_array_equal(td[seat, "observation"][0].numpy(), frames[0]["obs"][seat])
    for i, frame in enumerate(frames[1:], start=1):
        for seat in SEATS:
            td[seat, "action"] = torch.from_numpy(frame["actions"][seat]).reshape(1, 1)
        td = env.step(td)
        after = td["next"]
        for seat in SEATS:
            np.testing.assert_array_equal(after[seat, "observation"][0].numpy(), frame["obs"][seat], err_msg=f"{i}")
            assert float(after[seat, "reward"]) == frame["rewards"][seat], (i, seat)
            assert bool(after[seat, "terminated"]) == frame["terminated"][seat], (i, seat)
            assert bool(after[seat, "truncated"]) == frame["truncated"][seat], (i, seat)
            for key, expected in frame["infos"][seat].items():
                got = after[seat, "info", key]
                assert got.dtype.is_floating_point or got.dtype == torch.bool, (key, got.dtype)
                assert float(got) == np.float32(expected), (i, seat, key, float(got), expected)
        assert bool(after["done"]) == (i == len(frames) - 1), f"the trial ends at frame {len(frames) - 1}, not {i}"
        td = step_mdp(td)
    info = after["tilt_x", "info"]
    assert float(info["success"]) == 1 and int(info["frame"]) == len(frames) - 1 == last["frame"]
    assert int(info["score"]) == last["score"] == 200 - last["frame"] > 0


def test_the_task_env_is_the_noisy_one():
    """The sensor-noise task under the wrapper sees its noise: the same actions, other observations."""
    clean, noisy = (
        direct_trial(coplay.parallel_env(), SEED),
        direct_trial(coplay.make_env("maze-sensor-noise-v1"), SEED),
    )
    assert not np.array_equal(clean[1]["obs"]["tilt_x"], noisy[1]["obs"]["tilt_x"])
    env = wrap(coplay.make_env("maze-sensor-noise-v1"))
    td = env.reset(seed=SEED)
    for seat in SEATS:
        td[seat, "action"] = torch.from_numpy(noisy[1]["actions"][seat]).reshape(1, 1)
    np.testing.assert_array_equal(env.step(td)["next", "tilt_x", "observation"][0].numpy(), noisy[1]["obs"]["tilt_x"])
