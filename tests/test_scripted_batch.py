"""Scripted partners for N worlds in one array call play, world by world, what one partner per world plays."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from scipy import stats

from coplay import MazeConfig, preset
from coplay.play.seat_vector import PartnerPerWorld, SeatVectorEnv
from partners.adaptive import Learnt
from partners.adaptive_batch import AdaptiveForAll
from partners.batched import batched_partner
from partners.registry import make_partner
from partners.scripted_batch import ScriptedForAll, WaypointForAll


def play_both(
    spec: str, n: int, frames: int, seat: str = "tilt_y", config: MazeConfig | None = None
) -> tuple[list, object, PartnerPerWorld]:
    """The batched partner and N separate ones in the partner seat of two SeatVectorEnvs seeded alike; the agent's
    seat plays the scripted expert's moves (the same in both). Every world's actions must be equal bit for bit.
    The rewards of trials that ended at the goal, the batched partner and the separate ones."""
    agent_seat = "tilt_x" if seat == "tilt_y" else "tilt_y"
    batched = batched_partner(spec, n, seat=seat, config=config)
    separate = PartnerPerWorld([make_partner(spec, config, seat=seat) for _ in range(n)])
    envs = [SeatVectorEnv(n, partner, seat=agent_seat, config=config) for partner in (batched, separate)]
    agent = batched_partner("scripted:intermediate", n, seat=agent_seat, config=config)
    agent.reset(agent_seat, range(n), range(n))
    obs = [env.reset(seed=11)[0] for env in envs]
    ends = []
    for _ in range(frames):
        assert np.array_equal(obs[0], obs[1])
        assert np.array_equal(envs[0]._partner_obs, envs[1]._partner_obs)
        together, alone = batched.act(envs[0]._partner_obs), separate.act(envs[1]._partner_obs)
        assert together.dtype == np.float32 and together.shape == (n, 1)
        assert np.array_equal(together, alone), "a world's batched partner acted otherwise than its own partner"
        action = agent.act(obs[0])
        steps = [env.step(action) for env in envs]
        obs = [step[0] for step in steps]
        done = steps[0][2] | steps[0][3]
        if done.any():
            agent.reset(agent_seat, np.flatnonzero(done).tolist(), [None] * int(done.sum()))
        ends.extend(steps[0][1][steps[0][2]].tolist())
    for env in envs:
        env.close()
    return ends, batched, separate


@pytest.mark.parametrize(
    ("spec", "seat", "maze"),
    [
        ("scripted:P3", "tilt_y", "paper"),
        ("scripted:novice", "tilt_x", "latency"),  # a longer reaction delay: more frames remembered
        ("scripted:S7", "tilt_y", "authors"),
        ("waypoint", "tilt_x", "paper"),
        ("waypoint:noise=0.2", "tilt_y", "paper"),
    ],
)
def test_each_world_plays_what_its_own_partner_plays_bit_for_bit(spec: str, seat: str, maze: str) -> None:
    ends = play_both(spec, 7, 230, seat=seat, config=preset(maze))[0]
    assert ends, "trials ended at the goal, and the partners were reset mid-run"


def test_the_batched_kinds_are_chosen_and_others_stay_per_world() -> None:
    assert isinstance(batched_partner("scripted:expert", 3), ScriptedForAll)
    assert isinstance(batched_partner("waypoint:noise=0.1", 3), WaypointForAll)
    assert isinstance(batched_partner("adaptive:P1", 3), AdaptiveForAll)
    assert isinstance(batched_partner("personas:P1,P2", 3), PartnerPerWorld)  # a persona drawn anew per trial
    with pytest.raises(ValueError, match=r"shape \(3, 8\)"):
        batched_partner("scripted:expert", 3).act(np.zeros((4, 8), np.float32))


def test_worlds_draw_their_own_noise_with_the_spread_of_one_partner() -> None:
    """Equal in distribution: the tremor one world's person shows over many frames is another world's, and one
    separate person's, and worlds with different seeds do not share draws."""
    n, frames = 16, 400
    partner = batched_partner("scripted:novice", n)
    partner.reset("tilt_y", range(n), range(100, 100 + n))
    still = np.zeros((n, 8), np.float32)  # the ball at the centre, at rest: the action is the person's noise
    actions = np.stack([partner.act(still)[:, 0] for _ in range(frames)])
    one = make_partner("scripted:novice", seat="tilt_y")
    one.reset("tilt_y", seed=7)
    alone = np.array([one.act(still[0])[0] for _ in range(frames)])
    steps = np.diff(actions, axis=0)  # the tremor's frame-to-frame changes (the slow aim drift cancels)
    for w in range(n):
        assert stats.ks_2samp(steps[:, w], np.diff(alone)).pvalue > 1e-3, w
    correlations = np.corrcoef(steps.T)[np.triu_indices(n, 1)]
    assert np.abs(correlations).max() < 0.3, "two worlds' draws are not independent"


@pytest.mark.parametrize(("spec", "seat"), [("adaptive:P1", "tilt_y"), ("adaptive:P4", "tilt_x")])
def test_each_worlds_adaptive_person_learns_trial_by_trial_what_its_own_person_learns(spec: str, seat: str) -> None:
    """Short trials (40 frames), so that every world's person practises, tires and fits its partner many times;
    world by world, the actions and what was learnt are those of one ``AdaptiveHuman`` per world."""
    config = dataclasses.replace(preset("paper"), max_frames=40)
    batched, separate = play_both(spec, 5, 330, seat=seat, config=config)[1:]
    assert isinstance(batched, AdaptiveForAll)
    learnt = batched.learnt_states()
    assert learnt == [person.learnt_state() for person in separate.partners]
    assert min(state["trials"] for state in learnt) >= 7, "every world played and learnt from several trials"
    fresh = Learnt.fresh(batched.learning).partner_gain
    assert any(state["partner_gain"] != fresh for state in learnt), "the people fitted their partner"


def test_adaptive_people_start_from_the_learnt_state_the_spec_names(tmp_path) -> None:
    person = make_partner("adaptive:P2", seat="tilt_y")
    state = {"trials": 12, "since_rest": 2, "partner_gain": 0.9, "partner_lag": 0.1}
    person.load_learnt_state(state)
    (tmp_path / "partner-tilt_y.json").write_text(json.dumps({"name": "P2", "learnt": state}))
    batched = batched_partner(f"adaptive:P2:from={tmp_path / 'partner-tilt_y.json'}", 3, seat="tilt_y")
    assert batched.learnt_states() == [state] * 3
    still = np.zeros((3, 8), np.float32)
    batched.reset("tilt_y", range(3), [5, 5, 5])
    person.reset("tilt_y", seed=5)
    assert np.array_equal(batched.act(still)[:, 0], np.repeat(person.act(still[0]), 3)), "the practised person plays"
