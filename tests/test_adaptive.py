"""AdaptiveHuman: practice along the power law, fatigue and rest, adaptation to a new partner, checkpoint and resume."""

import dataclasses
import tomllib

import numpy as np
import pytest

import coplay
from coplay.core.errors import ConfigError
from coplay.env import MazeEnv
from coplay.play import run_trials
from partners import Persona, ScriptedHuman, make_partner
from partners.adaptive import (
    Adaptation,
    AdaptiveHuman,
    Fatigue,
    Learning,
    load_adaptive_personas,
    make_adaptive,
)
from trainers.protocol import parse_protocol
from trainers.runner import ProtocolRun

PEOPLE = load_adaptive_personas()


def play(person, partner, trials, seed=0):
    return run_trials(coplay.parallel_env(), {"tilt_y": person, "tilt_x": partner}, trials, seed=seed)


def test_the_shipped_people_learn_and_play_three_ways():
    assert set(PEOPLE) == {f"P{i}" for i in range(1, 8)}
    strategies = {p.strategy for p, _ in PEOPLE.values()}
    assert {"stop-first", "carry", "steady"} <= strategies and any(p.waits_for > 0 for p, _ in PEOPLE.values())
    for persona, learning in PEOPLE.values():
        assert learning.practice is not None and learning.adaptation is not None
        for key in ("reaction_delay", "motor_noise", "target_noise"):
            assert getattr(learning.practice, key) < getattr(persona, key), (persona.name, key)
    assert isinstance(make_partner("adaptive:P3", coplay.MazeConfig(), seat="tilt_y"), AdaptiveHuman)


def test_delay_and_noise_fall_with_practice_along_the_persona_curve():
    persona, learning = PEOPLE["P1"]
    person = AdaptiveHuman(persona, dataclasses.replace(learning, fatigue=None, adaptation=None))
    seen = []
    for _trial in range(12):
        seen.append(person.persona)
        play(person, ScriptedHuman("expert"), 1)
    practice = learning.practice
    assert seen[0].reaction_delay == persona.reaction_delay, "the first trial is played with the initial traits"
    for n, traits in enumerate(seen):
        expected = practice.at(persona, n)
        for key in ("reaction_delay", "motor_noise", "target_noise"):
            assert getattr(traits, key) == pytest.approx(expected[key])
    delays = [t.reaction_delay for t in seen]
    assert all(a > b for a, b in zip(delays, delays[1:], strict=False)), "strictly better with every trial"
    assert practice.at(persona, 10**6)["reaction_delay"] == pytest.approx(practice.reaction_delay, abs=1e-3)
    # The power law: after n trials, (T - final) / (initial - final) = (1 + n) ** -rate
    share = (delays[9] - practice.reaction_delay) / (persona.reaction_delay - practice.reaction_delay)
    assert share == pytest.approx(10**-practice.rate)


def test_fatigue_grows_within_a_block_and_a_rest_recovers_it():
    persona = Persona(name="tiring", motor_noise=0.01, target_noise=0.01)
    person = AdaptiveHuman(persona, Learning(fatigue=Fatigue(noise_per_trial=0.1, block=3)))
    noise = []
    for _trial in range(7):
        noise.append(person.persona.motor_noise)
        play(person, ScriptedHuman("expert"), 1)
    assert noise == pytest.approx([0.01, 0.011, 0.012, 0.01, 0.011, 0.012, 0.01])


def test_a_person_meeting_a_new_partner_scores_lower_at_first_and_recovers():
    """A steady person used to an expert-like partner (the estimate at its reference) meets a hasty one."""
    persona, _ = PEOPLE["P3"]
    steady = dataclasses.replace(persona, reaction_delay=0.23, motor_noise=0.011, target_noise=0.007, strategy="steady")
    hasty = Persona(name="hasty agent", reaction_delay=0.2, motor_noise=0.005, target_noise=0.005, strategy="hasty")
    learning = Learning(adaptation=Adaptation())
    new, used = [], []
    for seed in range(24):
        person = AdaptiveHuman(steady, learning)
        new.append([r.score for r in play(person, ScriptedHuman(hasty), 9, seed=seed)])
        adapted = AdaptiveHuman(steady, learning)
        adapted.load_learnt_state(person.learnt_state())  # already used to this partner
        used.append([r.score for r in play(adapted, ScriptedHuman(hasty), 9, seed=seed)])
        assert person.learnt.partner_gain > 1.0 and person.pace < 0.9, "the hasty partner is quicker: slow down"
    new, used = np.array(new, dtype=float), np.array(used, dtype=float)
    assert new[:, :3].mean() < used[:, :3].mean() - 5, (new[:, :3].mean(), used[:, :3].mean())
    assert new[:, 3:].mean() > 0.9 * used[:, 3:].mean(), "recovered: as good as the adapted person"


def test_the_partner_estimate_follows_the_partner():
    persona, _ = PEOPLE["P1"]
    steady = dataclasses.replace(persona, strategy="steady")
    gains = {}
    for strategy in ("cautious", "hasty"):
        partner = Persona(name=strategy, reaction_delay=0.2, motor_noise=0.005, target_noise=0.005, strategy=strategy)
        person = AdaptiveHuman(steady, Learning(adaptation=Adaptation()))
        play(person, ScriptedHuman(partner), 12)
        gains[strategy] = person.learnt.partner_gain, person.pace
    assert gains["cautious"][0] < 0.7 < gains["hasty"][0]
    assert gains["cautious"][1] > 1 > gains["hasty"][1], "hurry next to a slow partner, slow down next to a quick one"


def test_bad_tables_and_states_are_named(tmp_path):
    path = tmp_path / "people.toml"
    path.write_text("[X]\nreaction_delay = 0.3\npractice = { reaction_delay = 0.2, motor_noise = 0.01 }\n")
    with pytest.raises(ConfigError, match=r"\[X.practice\]: .*target_noise"):
        load_adaptive_personas(path)
    path.write_text("[X]\nadaptation = { rate = 2 }\n")
    with pytest.raises(ConfigError, match="persona 'X': adaptation needs rate in"):
        load_adaptive_personas(path)
    path.write_text("[X]\nfatigue = { wobble = 1 }\n")
    with pytest.raises(ConfigError, match=r"\[X.fatigue\] has unknown key\(s\) \['wobble'\]"):
        load_adaptive_personas(path)
    with pytest.raises(ConfigError, match="unknown adaptive persona 'P9'; known: P1"):
        make_adaptive("P9")
    person = make_adaptive("P2")
    for bad in ({}, {"trials": 1, "since_rest": 0, "partner_gain": float("nan"), "partner_lag": 0.0},
                {"trials": -1, "since_rest": 0, "partner_gain": 1.0, "partner_lag": 0.0}):  # fmt: skip
        with pytest.raises(ConfigError, match="persona 'P2'"):
            person.load_learnt_state(bad)


# Played on a maze whose trials end after 40 frames.
CO_LEARNING = """
name = "tiny co-learning"
[[steps]]
kind = "train"
trials = 4
updates_per_trial = 5
[[steps]]
kind = "train"
trials = 4
updates_per_trial = 5
[[steps]]
kind = "test"
trials = 2
"""


def co_learning(out):
    import torch

    from trainers.config import SACConfig
    from trainers.sac import SACTrainer

    torch.manual_seed(5)
    env = MazeEnv(coplay.MazeConfig(max_frames=40))
    protocol = parse_protocol(tomllib.loads(CO_LEARNING), "tiny.toml", CO_LEARNING)
    players = {"tilt_x": SACTrainer(SACConfig(compile=False), seat="tilt_x", maze=env.config),
               "tilt_y": make_partner("adaptive:P4", env.config, seat="tilt_y")}  # fmt: skip
    return ProtocolRun(protocol, players, env=env, seed=5, out=out, partner_specs={"tilt_y": "adaptive:P4"},
                       progress=False)  # fmt: skip


class Interrupted(Exception):
    pass


def test_a_co_learning_run_with_an_adaptive_person_resumes_as_if_uninterrupted(tmp_path):
    whole = co_learning(tmp_path / "whole")
    history = whole.run()
    learnt = whole.seats["tilt_y"].learnt_state()
    assert learnt["trials"] == 10

    broken = co_learning(tmp_path / "broken")
    train = broken._train

    def crash_in_second_train(step, index):
        train(step, index)
        if index == 1:
            raise Interrupted

    broken._train = crash_in_second_train
    with pytest.raises(Interrupted):
        broken.run()
    resumed = ProtocolRun.resume(tmp_path / "broken", progress=False)
    assert resumed.seats["tilt_y"].learnt_state()["trials"] == 4, "the person's practice was checkpointed"
    assert resumed.run() == history
    assert resumed.seats["tilt_y"].learnt_state() == learnt
    # The person as the run left them, for what comes after (the study's cross-play): adaptive:NAME:from=FILE
    saved = tmp_path / "whole" / "partner-tilt_y.json"
    again = make_partner(f"adaptive:P4:from={saved}", coplay.MazeConfig(), seat="tilt_y")
    assert again.learnt_state() == learnt and again.persona == whole.seats["tilt_y"].persona
    with pytest.raises(ConfigError, match="is not what adaptive persona P2 learnt"):
        make_partner(f"adaptive:P2:from={saved}", coplay.MazeConfig(), seat="tilt_y")
    with pytest.raises(ConfigError, match="give adaptive:NAME or adaptive:NAME:from=FILE"):
        make_partner("adaptive:P4:to=x", coplay.MazeConfig(), seat="tilt_y")


def test_the_three_ways_of_the_adaptive_people_play_measurably_differently():
    """stop-first brings the ball slowly through the opening, carry quickly; the waiting one holds still at first."""
    from tests.test_scripted import _ball_paths

    crossing = {}
    for strategy in ("stop-first", "steady", "carry"):
        persona = Persona(name=strategy, reaction_delay=0.2, motor_noise=0.0, target_noise=0.0, strategy=strategy)
        speeds = []
        for path in _ball_paths(persona, ScriptedHuman("expert")):
            x, y = path[:, 0], path[:, 1]
            near = np.abs(x + y) < 0.05  # within 5 cm of the opening's axis ...
            near &= np.abs(x - y) < 0.05  # ... and of the opening
            speeds += list(np.hypot(path[near, 2], path[near, 3]))
        crossing[strategy] = float(np.mean(speeds))
    assert crossing["stop-first"] < 0.9 * crossing["steady"] and crossing["steady"] < 0.9 * crossing["carry"], crossing
    waiting, _ = PEOPLE["P4"]
    assert waiting.waits_for > 0
    still = _ball_paths(dataclasses.replace(waiting, motor_noise=0.0), make_partner("zero", coplay.MazeConfig()), 1)
    assert np.abs(still[0][:, 4]).max() < 1e-6, "next to a partner who never moves, they never start"
