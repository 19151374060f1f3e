"""coplay.vector: N batched mazes play exactly what N separate MazeEnvs play, on every face."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torchrl.envs.utils import check_env_specs

from coplay import MazeConfig, MazeEnv, SingleSeatEnv, preset
from coplay.play.seat_vector import PartnerPerWorld, SeatVectorEnv
from coplay.vector import VectorMazeEnv, vector_env
from partners.batched import LearnedForAll, batched_partner
from partners.registry import make_partner
from trainers.checkpoint import save_checkpoint
from trainers.sac import SACTrainer
from trainers.torchrl_vector import vector_torchrl_env

SEEDS = 100


def experts(n: int, seat: str, first_seed: int) -> list:
    players = [make_partner("scripted:expert", seat=seat) for _ in range(n)]
    for i, player in enumerate(players):
        player.reset(seat, seed=first_seed + i)
    return players


def play_both(configs: list[MazeConfig], frames: int, threads: int) -> tuple[int, int]:
    """Two experts per world (with a shove outside [-1, 1] now and then) in the vector env and in MazeEnvs."""
    n = len(configs)
    vec = VectorMazeEnv(n, configs, threads=threads)
    singles = [MazeEnv(c) for c in configs]
    obs, _ = vec.reset(seed=SEEDS)
    single_obs = [env.reset(seed=SEEDS + i)[0]["tilt_x"] for i, env in enumerate(singles)]
    for i in range(n):
        assert np.array_equal(obs["tilt_x"][i], single_obs[i])
    x, y = experts(n, "tilt_x", 0), experts(n, "tilt_y", 50)
    shove = np.random.default_rng(1)
    successes = ends = 0
    for _ in range(frames):
        ax = np.stack([p.act(o) for p, o in zip(x, obs["tilt_x"], strict=True)])
        ay = np.stack([p.act(o) for p, o in zip(y, obs["tilt_y"], strict=True)])
        ax += (shove.random((n, 1)) < 0.05) * shove.uniform(-2, 2, (n, 1)).astype(np.float32)
        obs, rewards, terminated, truncated, infos = vec.step({"tilt_x": ax, "tilt_y": ay})
        info = infos["tilt_x"]
        for i, env in enumerate(singles):
            o1, r1, te1, tr1, i1 = env.step({"tilt_x": ax[i], "tilt_y": ay[i]})
            one = i1["tilt_x"]
            assert rewards["tilt_x"][i] == r1["tilt_x"]
            assert terminated["tilt_x"][i] == te1["tilt_x"] and truncated["tilt_x"][i] == tr1["tilt_x"]
            if te1["tilt_x"] or tr1["tilt_x"]:
                ends += 1
                successes += te1["tilt_x"]
                assert info["_final_obs"][i]
                assert np.array_equal(info["final_obs"][i], o1["tilt_x"])
                final = info["final_info"]
                for key in one:  # every key of MazeEnv's info
                    assert final[key][i] == one[key], key
                o1, reset_info = env.reset()
                assert info["start_corner"][i] == reset_info["tilt_x"]["start_corner"]
                x[i].reset("tilt_x")
                y[i].reset("tilt_y")
            else:
                assert "_final_obs" not in info or not info["_final_obs"][i]  # Gymnasium: the key only when one ended
                for key in one:
                    assert info[key][i] == one[key], key
            assert np.array_equal(obs["tilt_x"][i], o1["tilt_x"]), f"world {i} drifted"
    vec.close()
    return successes, ends


@pytest.mark.parametrize("threads", [1, 2])
def test_worlds_play_what_separate_maze_envs_play_bit_for_bit(threads: int) -> None:
    successes, ends = play_both([MazeConfig()] * 5, 260, threads)
    assert successes >= 5 and ends >= successes  # trials ended by the goal and auto-reset mid-run


def test_each_world_may_have_physics_of_its_own() -> None:
    """Domain randomisation: world i with its own MazeConfig plays what MazeEnv(config_i) plays."""
    configs = [MazeConfig(), preset("latency"), MazeConfig(friction=(0.5, 5e-4, 1.5e-3)), preset("solid-ball"),
               preset("sensor-noise"), preset("latency")]  # fmt: skip
    successes, _ = play_both(configs, 150, threads=2)
    assert successes >= 1


def test_reset_seeds_world_i_with_seed_plus_i_and_spaces_are_batched() -> None:
    env = vector_env(3)
    obs, infos = env.reset(seed=4)
    corners = infos["tilt_y"]["start_corner"]
    assert corners.tolist() == [0, 0, 0] and infos["tilt_y"]["_start_corner"].all()
    assert obs["tilt_x"].shape == (3, 8) and obs["tilt_x"].dtype == np.float32
    assert env.observation_space("tilt_x").shape == (3, 8) and env.action_space("tilt_y").shape == (3, 1)
    assert env.observation_space("tilt_x").contains(obs["tilt_x"])
    _, infos = env.reset()  # no seed: each world takes its next start in turn, as a MazeEnv does
    assert infos["tilt_x"]["start_corner"].tolist() == [1, 1, 1]
    env.close()


def test_without_autoreset_a_finished_world_waits_for_reset_worlds() -> None:
    env = vector_env(2, config=MazeConfig(max_frames=3), autoreset=False)
    env.reset(seed=0)
    still = {"tilt_x": np.zeros((2, 1)), "tilt_y": np.zeros((2, 1))}
    for _ in range(3):
        _, _, _, truncated, infos = env.step(still)
    assert truncated["tilt_x"].all() and "final_obs" not in infos["tilt_x"]
    with pytest.raises(RuntimeError, match=r"worlds \[0, 1\] have finished"):
        env.step(still)
    obs = env.reset_worlds(np.array([True, False]), seeds=[9])
    assert np.array_equal(obs["tilt_x"][0], MazeEnv(MazeConfig(max_frames=3)).reset(seed=9)[0]["tilt_x"])
    with pytest.raises(RuntimeError, match=r"worlds \[1\]"):
        env.step(still)
    env.close()


@settings(max_examples=40, deadline=None)
@given(
    world=st.integers(0, 3),
    seat=st.sampled_from(["tilt_x", "tilt_y"]),
    bad=st.sampled_from([float("nan"), float("inf"), -float("inf")]),
)
def test_a_non_finite_action_in_any_world_is_refused_before_anything_moves(world: int, seat: str, bad: float) -> None:
    env = _shared_env()
    before = env.state()
    actions = {"tilt_x": np.full((4, 1), 0.5), "tilt_y": np.full((4, 1), -0.5)}
    actions[seat][world, 0] = bad
    with pytest.raises(ValueError, match=rf"seat '{seat}' in world {world} is .*finite"):
        env.step(actions)
    assert np.array_equal(env.state(), before)


_ENV: list[VectorMazeEnv] = []


def _shared_env() -> VectorMazeEnv:
    if not _ENV:
        _ENV.append(vector_env(4, threads=2))
        _ENV[0].reset(seed=0)
    return _ENV[0]


@pytest.mark.parametrize(
    ("actions", "message"),
    [
        ({"tilt_x": np.zeros((4, 1))}, "no actions for seat 'tilt_y'"),
        ({"tilt_x": np.zeros((4, 1)), "tilt_y": np.zeros((4, 1)), "tilt_z": 0}, "unknown seat"),
        ({"tilt_x": np.zeros((3, 1)), "tilt_y": np.zeros((4, 1))}, r"shape \(4, 1\), got \(3, 1\)"),
        ({"tilt_x": np.array(["a"] * 4), "tilt_y": np.zeros((4, 1))}, "not numeric"),
        ([0.0, 0.0], "must be a dict"),
    ],
)
def test_bad_actions_name_what_was_wrong(actions: object, message: str) -> None:
    env = _shared_env()
    with pytest.raises(ValueError, match=message):
        env.step(actions)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"num_envs": 0}, "positive int"),
        ({"num_envs": 2, "config": [MazeConfig()]}, "sequence of 2"),
        ({"num_envs": 2, "config": MazeConfig(), "preset": "paper"}, "not both"),
        ({"num_envs": 2, "threads": 0}, "threads must be a positive int"),
    ],
)
def test_bad_construction_is_refused(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        VectorMazeEnv(**kwargs)


def test_the_gymnasium_face_plays_what_single_seat_envs_play() -> None:
    """SeatVectorEnv world i, its partner included, equals SingleSeatEnv.reset(seed=S + i), auto-resets and all."""
    n, seed = 4, 3
    env = SeatVectorEnv(n, batched_partner("scripted:expert", n, seat="tilt_y"), "tilt_x")
    singles = [SingleSeatEnv(make_partner("scripted:expert"), "tilt_x") for _ in range(n)]
    obs, _ = env.reset(seed=seed)
    single_obs = [s.reset(seed=seed + i)[0] for i, s in enumerate(singles)]
    me, me_too = experts(n, "tilt_x", 0), experts(n, "tilt_x", 0)
    successes = 0
    for _ in range(240):
        actions = np.stack([p.act(o) for p, o in zip(me, obs, strict=True)])
        obs, rewards, terminated, truncated, _ = env.step(actions)
        for i, single in enumerate(singles):
            o1, r1, te1, tr1, _ = single.step(me_too[i].act(single_obs[i]))
            assert rewards[i] == r1 and terminated[i] == te1 and truncated[i] == tr1
            if te1 or tr1:
                successes += te1
                o1, _ = single.reset()
                me[i].reset("tilt_x")
                me_too[i].reset("tilt_x")
            single_obs[i] = o1
            assert np.array_equal(obs[i], o1)
    assert successes >= 4
    assert env.observation_space.shape == (n, 8) and env.single_action_space.shape == (1,)
    assert env.metadata["autoreset_mode"].value == "SameStep"
    env.close()


def test_a_learned_partner_acts_in_all_worlds_in_one_forward(tmp_path) -> None:
    torch.manual_seed(3)
    agent_file = save_checkpoint(tmp_path / "agent-tilt_x.pt", SACTrainer(seat="tilt_x"), full=False)
    partner = batched_partner(f"learned:{agent_file}", 5, seat="tilt_x")
    assert isinstance(partner, LearnedForAll)
    obs = vector_env(5).reset(seed=0)[0]["tilt_x"]
    alone = make_partner(f"learned:{agent_file}", seat="tilt_x")
    together = partner.act(obs)
    assert together.shape == (5, 1)
    for i in range(5):
        np.testing.assert_allclose(together[i], alone.act(obs[i]), rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match="finite"):
        partner.act(np.full((5, 8), np.nan))


def test_partner_per_world_refuses_the_wrong_number_of_worlds() -> None:
    partner = PartnerPerWorld([make_partner("zero")] * 2)
    with pytest.raises(ValueError, match="2 partners cannot act in 3 worlds"):
        partner.act(np.zeros((3, 8), np.float32))


def test_the_torchrl_face_has_sound_specs_and_plays_the_vector_env() -> None:
    env = vector_torchrl_env(3)
    check_env_specs(env)
    env.set_seed(7)
    torch.manual_seed(0)
    rollout = env.rollout(420, break_when_any_done=False)  # past a trial's 200 frames: partial resets happen
    assert rollout.batch_size == (3, 420) and rollout["next", "done"].sum() >= 3
    plain = vector_env(3, autoreset=False)
    obs, _ = plain.reset(seed=7)
    for t in range(420):
        actions = {seat: rollout[seat, "action"][:, t, 0].numpy() for seat in ("tilt_x", "tilt_y")}
        obs, _, terminated, truncated, _ = plain.step(actions)
        assert np.array_equal(obs["tilt_y"], rollout["next", "tilt_y", "observation"][:, t, 0].numpy())
        done = terminated["tilt_x"] | truncated["tilt_x"]
        if done.any():
            plain.reset_worlds(done)
    env.close()
    plain.close()


def test_stepping_some_worlds_leaves_the_others_as_they_were() -> None:
    env = vector_env(3, autoreset=False)
    obs, _ = env.reset(seed=2)
    alone = MazeEnv()
    alone.reset(seed=3)
    push = {"tilt_x": np.full((3, 1), 0.7), "tilt_y": np.full((3, 1), -0.4)}
    for _ in range(5):
        after, rewards, _, _, infos = env.step(push, worlds=[1])
        expected = alone.step({"tilt_x": np.array([0.7]), "tilt_y": np.array([-0.4])})[0]["tilt_x"]
        assert np.array_equal(after["tilt_x"][1], expected)
    assert np.array_equal(after["tilt_x"][[0, 2]], obs["tilt_x"][[0, 2]])
    assert rewards["tilt_x"].tolist() == [0.0, -1.0, 0.0]
    assert infos["tilt_x"]["_frame"].tolist() == [False, True, False] and infos["tilt_x"]["frame"][1] == 5
    obs = env.reset_worlds([0], seeds=[None], options={"start_corner": 2})
    assert np.array_equal(obs["tilt_x"][0], MazeEnv().reset(options={"start_corner": 2})[0]["tilt_x"])
    env.close()


def test_worlds_are_named_by_a_bool_mask_or_integer_indices_only() -> None:
    env = vector_env(3, autoreset=False)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="bool mask of 3 or world indices"):
        env.reset_worlds(np.array([0.0, 1.0]))
    with pytest.raises(ValueError, match=r"in \[0, 3\)"):
        env.reset_worlds([3])
    obs = env.reset_worlds(np.array([2]), seeds=np.array([7]))  # numpy seeds are taken as ints
    assert np.array_equal(obs["tilt_x"][2], MazeEnv().reset(seed=7)[0]["tilt_x"])
    env.close()


@pytest.mark.parametrize(
    ("seeds", "options", "error"),
    [
        ([3, -1], None, "Seed must be"),  # gymnasium's own refusal of a negative seed
        ([None, None], [None, {"start_corner": 99}], "start_corner"),
        ([None, None], [None, {"state": [0.0] * 7}], "8 numbers"),
    ],
)
def test_a_refused_reset_of_worlds_of_several_mazes_changes_nothing(seeds: list, options: list, error: str) -> None:
    env = VectorMazeEnv(3, [MazeConfig(), preset("latency"), preset("sensor-noise")])
    env.reset(seed=1)
    move = {seat: np.full((3, 1), 0.7, np.float32) for seat in ("tilt_x", "tilt_y")}
    for _ in range(3):
        env.step(move)
    frames = env.step(move)[4]["tilt_x"]["frame"].copy()
    state = env.state()
    with pytest.raises(Exception, match=error):
        env.reset_worlds([0, 2], seeds=seeds, options=options)
    assert np.array_equal(env.state(), state)
    after = env.step(move)[4]["tilt_x"]["frame"]
    assert after.tolist() == (frames + 1).tolist(), "every world went on with its trial"
    with pytest.raises(ValueError, match="reset once"):
        env.reset_worlds([1, 1])
    env.close()
