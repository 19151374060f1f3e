"""Recorded humans played again: replays (open and closed loop) and behaviour-cloned proxies."""

import numpy as np
import pytest
import torch

import coplay
from coplay.physics.tray import STATE_NAMES
from coplay.play import Summary, run_trials
from coplay.play.recording import Recorder, load
from partners import ProxyPartner, Random, ReplayPartner, ScriptedHuman, Zero
from partners.proxy import FORMAT_VERSION, ProxyFileError

SEED = 31


def record(path, partners, n, seed=SEED):
    env = coplay.parallel_env()
    results = run_trials(env, partners, n, recorder=Recorder(path, config=env.config, partners=partners), seed=seed)
    return load(path), results


@pytest.fixture(scope="module")
def humans(tmp_path_factory):
    """An expert (tilt_x) with an intermediate (tilt_y): 70 recorded trials."""
    path = tmp_path_factory.mktemp("rec") / "humans"
    return record(path, {"tilt_x": ScriptedHuman("expert"), "tilt_y": ScriptedHuman("intermediate")}, 70)


def states(recording, trials):
    return [np.stack([recording.trials[i].table.column(n).to_numpy() for n in STATE_NAMES], 1) for i in trials]


def test_open_loop_replay_of_both_seats_reproduces_the_trajectory(humans, tmp_path):
    recording, _ = humans
    replay = {seat: ReplayPartner(recording, seat, "open-loop", trials=range(12)) for seat in ("tilt_x", "tilt_y")}
    again, _ = record(tmp_path / "again", replay, 12)
    for a, b in zip(states(recording, range(12)), states(again, range(12)), strict=True):
        assert a.shape == b.shape and np.array_equal(a, b)


def test_closed_loop_replay_next_to_the_same_partner(humans):
    recording, original = humans
    replay = {"tilt_x": ScriptedHuman("expert"), "tilt_y": ReplayPartner(recording, "tilt_y", "closed-loop")}
    replayed = run_trials(coplay.parallel_env(), replay, 70, seed=SEED)
    before, after = Summary.of(original), Summary.of(replayed)
    assert abs(before.success_rate - after.success_rate) <= 0.10
    # The hand's recorded angle through the P-law against the live tray gives back the same actions.
    assert [r.frames for r in replayed] == [r.frames for r in original]


def test_a_replay_goes_round_its_trials_and_counts_the_rounds(humans):
    recording, _ = humans
    replay = ReplayPartner(recording, "tilt_y", trials=[3, 5])
    seen = []
    for _ in range(5):
        replay.reset("tilt_y")
        replay.act(np.zeros(8, np.float32))
        seen.append((replay.step_info()["replay_trial"], replay.step_info()["replay_round"]))
    assert seen == [(3, 0), (5, 0), (3, 1), (5, 1), (3, 2)]


def test_a_replay_that_runs_out_holds_still_and_says_so(humans):
    recording, original = humans
    short = min(range(70), key=lambda i: original[i].frames)  # the quickest trial
    replay = ReplayPartner(recording, "tilt_y", "open-loop", trials=[short])
    env = coplay.parallel_env()
    obs, _ = env.reset(options={"start_corner": original[short].start_corner})
    replay.reset("tilt_y")
    for frame in range(original[short].frames + 5):
        action = replay.act(obs["tilt_y"])
        info = replay.step_info()
        assert info["replay_exhausted"] == (frame >= original[short].frames)
        if info["replay_exhausted"]:
            assert action[0] == 0.0
        if not env.agents:
            break
        obs, *_ = env.step({"tilt_x": np.zeros(1), "tilt_y": action})


def test_replay_refuses_what_it_cannot_do(humans, tmp_path):
    recording, _ = humans
    with pytest.raises(ValueError, match=r"no recorded trial\(s\) \[99\]"):
        ReplayPartner(recording, "tilt_y", trials=[99])
    with pytest.raises(ValueError, match="replay mode"):
        ReplayPartner(recording, "tilt_y", "backwards")
    with pytest.raises(ValueError, match="replays tilt_y.*cannot play tilt_x"):
        ReplayPartner(recording, "tilt_y").reset("tilt_x")
    machine, _ = record(tmp_path / "random", {"tilt_x": Random(), "tilt_y": Zero()}, 1)
    with pytest.raises(ValueError, match="tilt_x has no recorded intent.*open-loop"):
        ReplayPartner(machine, "tilt_x", "closed-loop")
    ReplayPartner(machine, "tilt_x", "open-loop")  # open loop needs only the actions


@pytest.fixture(scope="module")
def proxy(humans):
    recording, _ = humans
    train = load(recording.path)
    train.trials = train.trials[:50]
    return ProxyPartner.fit([train], "tilt_y", seed=0)


def test_a_proxy_predicts_held_out_actions_better_than_a_constant(humans, proxy):
    recording, _ = humans
    held_out = load(recording.path)
    train_actions = np.concatenate([t.table.column("action_tilt_y").to_numpy() for t in held_out.trials[:50]])
    held_out.trials = held_out.trials[50:]
    predicted, recorded = proxy.predicted_actions([held_out])
    proxy_mse = np.mean((predicted - recorded) ** 2)
    constant_mse = np.mean((np.mean(np.clip(train_actions, -1, 1)) - recorded) ** 2)
    assert proxy_mse == pytest.approx(proxy.action_error([held_out]))
    assert proxy_mse < 0.5 * constant_mse


def test_a_proxy_plays_like_the_persona(humans, proxy):
    _, original = humans
    played = run_trials(coplay.parallel_env(), {"tilt_x": ScriptedHuman("expert"), "tilt_y": proxy}, 30, seed=SEED + 1)
    assert abs(Summary.of(played).success_rate - Summary.of(original).success_rate) <= 0.15


def test_proxy_files_round_trip_and_bad_ones_are_refused(proxy, tmp_path):
    path = proxy.save(tmp_path / "p.pt")
    again = ProxyPartner.load(path, stochastic=False)
    probe = np.random.default_rng(0).uniform(-0.1, 0.1, size=(5, 8 * proxy.history)).astype(np.float32)
    np.testing.assert_array_equal(again._predict(probe), proxy._predict(probe))
    assert again.describe()["params"]["target"] == "intent"

    payload = torch.load(path, weights_only=True)
    torch.save({**payload, "format_version": FORMAT_VERSION + 1}, tmp_path / "newer.pt")
    with pytest.raises(ProxyFileError, match="proxy format version 2; this coplay reads version 1"):
        ProxyPartner.load(tmp_path / "newer.pt")
    (tmp_path / "cut.pt").write_bytes(path.read_bytes()[:200])
    with pytest.raises(ProxyFileError, match="cut.pt: corrupt"):
        ProxyPartner.load(tmp_path / "cut.pt")
    torch.save({"weights": torch.zeros(3)}, tmp_path / "foreign.pt")
    with pytest.raises(ProxyFileError, match="not a coplay proxy file"):
        ProxyPartner.load(tmp_path / "foreign.pt")
    with pytest.raises(ProxyFileError, match="no such proxy file"):
        ProxyPartner.load(tmp_path / "absent.pt")
    with pytest.raises(ValueError, match="cloned from tilt_y; it cannot play tilt_x"):
        again.reset("tilt_x")
    described = again.describe()
    assert described["file"] == str(path) and len(described["sha256"]) == 64
