"""ScriptedHuman: personas as data, the paper's P-law, delay, either seat; the game's difficulty in numbers."""

import dataclasses

import numpy as np
import pytest

import coplay
from coplay.play import Summary, run_trials
from partners import PERSONAS, Persona, Random, ScriptedHuman, Zero, load_personas
from partners.waypoint import AXIS, THETA


def test_the_persona_table():
    for name in ["expert", "intermediate", "novice", *(f"S{i}" for i in range(1, 11)), *(f"P{i}" for i in range(1, 8))]:
        assert name in PERSONAS
    traits = {dataclasses.astuple(dataclasses.replace(p, name="", description="")) for p in PERSONAS.values()}
    assert len(traits) == len(PERSONAS), "every persona is distinct"
    for p in PERSONAS.values():
        assert 0.15 <= p.reaction_delay <= 0.4


def test_personas_load_from_a_users_file(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text("[steady]\nreaction_delay = 0.2\nmotor_noise = 0.0\n")
    assert load_personas(path)["steady"] == Persona(name="steady", reaction_delay=0.2, motor_noise=0.0)
    path.write_text("[odd]\nwobble = 3\n")
    with pytest.raises(ValueError, match=r"persona 'odd': unknown trait\(s\) \['wobble'\]"):
        load_personas(path)
    with pytest.raises(ValueError, match="unknown persona 'zorro'"):
        ScriptedHuman("zorro")
    with pytest.raises(ValueError, match="reaction_delay"):
        Persona(name="late", reaction_delay=5.0)


@pytest.mark.parametrize("seat", ["tilt_x", "tilt_y"])
@pytest.mark.parametrize("preset, gain", [("paper", 2.0), ("authors", 5.0)])
def test_the_action_is_the_p_law_on_the_recorded_intent(seat, preset, gain):
    env = coplay.parallel_env(preset=preset)
    human = ScriptedHuman("intermediate", config=env.config)
    human.reset(seat, seed=4)
    obs, _ = env.reset()
    for _ in range(20):
        action = human.act(obs[seat])
        intent = human.step_info()["intent"]
        angle = obs[seat][AXIS[seat][1]]
        assert action[0] == pytest.approx(np.clip(gain * (intent - angle), -1, 1), abs=1e-6)
        obs, *_ = env.step({seat: action, ("tilt_y" if seat == "tilt_x" else "tilt_x"): np.zeros(1)})


def test_reaction_delay_shows_in_when_the_intent_changes():
    """A person 400 ms late reacts to a jump of the ball two frames after it."""
    late = ScriptedHuman(Persona(name="late", reaction_delay=0.4, motor_noise=0.0, target_noise=0.0))
    quick = ScriptedHuman(Persona(name="quick", reaction_delay=0.0, motor_noise=0.0, target_noise=0.0))
    here, there = np.zeros(8, np.float32), np.zeros(8, np.float32)
    here[:2], there[:2] = (0.05, -0.14), (0.15, -0.05)  # both on the goal side, the ball jumps
    for person in (late, quick):
        person.reset("tilt_y")
    intents = {"late": [], "quick": []}
    for obs in [here, here, there, there, there]:
        for person in (late, quick):
            person.act(obs)
            intents[person.name].append(person.step_info()["intent"])
    assert intents["quick"][2] != intents["quick"][1]
    assert intents["late"][2] == intents["late"][3] == intents["late"][1], "still reacting to the old place"
    assert intents["late"][4] == pytest.approx(intents["quick"][2])


def test_same_seed_same_person():
    runs = [
        run_trials(coplay.parallel_env(), {"tilt_x": ScriptedHuman("novice"), "tilt_y": ScriptedHuman("S4")}, 6, seed=8)
        for _ in range(2)
    ]
    assert runs[0] == runs[1]
    other = run_trials(
        coplay.parallel_env(), {"tilt_x": ScriptedHuman("novice"), "tilt_y": ScriptedHuman("S4")}, 6, seed=9
    )
    assert [r.frames for r in other] != [r.frames for r in runs[0]], "the seed matters"


TRIALS = 30


def summary(tilt_x, tilt_y):
    return Summary.of(run_trials(coplay.parallel_env(), {"tilt_x": tilt_x, "tilt_y": tilt_y}, TRIALS, seed=21))


def test_difficulty_and_collaboration_are_measurable():
    experts = summary(ScriptedHuman("expert"), ScriptedHuman("expert"))
    alone_x = summary(ScriptedHuman("expert"), Zero())
    alone_y = summary(Zero(), ScriptedHuman("expert"))
    with_random = summary(ScriptedHuman("expert"), Random())
    novices = summary(ScriptedHuman("novice"), ScriptedHuman("novice"))
    assert experts.success_rate >= 0.8
    assert alone_x.success_rate <= 0.1 and alone_y.success_rate <= 0.1
    # Clearly below: more than three standard errors apart.
    gap = 3 * max(experts.score_sem, with_random.score_sem, novices.score_sem)
    assert with_random.mean_score < experts.mean_score - gap
    assert novices.mean_score < experts.mean_score - gap


def _ball_paths(persona, partner, trials=3, seed=5):
    """Each trial's ball (x, y, speed) per frame, ``persona`` in tilt_x next to ``partner`` in tilt_y."""
    env = coplay.parallel_env()
    people = {"tilt_x": ScriptedHuman(persona, config=env.config), "tilt_y": partner}
    paths = []
    for trial in range(trials):
        obs, _ = env.reset(seed=seed + trial, options={"start_corner": trial % 3})
        for seat, person in people.items():
            person.reset(seat, seed=seed + trial)
        frames = []
        while env.agents:
            frames.append(obs["tilt_x"].copy())
            obs, *_ = env.step({seat: person.act(obs[seat]) for seat, person in people.items()})
        paths.append(np.array(frames))
    return paths


def test_a_persona_who_waits_holds_the_tray_level_until_the_ball_moves():
    patient = Persona(name="patient", reaction_delay=0.25, motor_noise=0.0, target_noise=0.0, waits_for=0.05)
    eager = dataclasses.replace(patient, name="eager", waits_for=0.0)
    # Next to a partner that never moves, the ball never starts: the one who waits never tilts.
    for path in _ball_paths(patient, Zero(), trials=1):
        assert np.abs(path[:, THETA]).max() < 1e-6
    assert np.abs(_ball_paths(eager, Zero(), trials=1)[0][:, THETA]).max() > 0.01
    # Next to the expert, who moves first, they join in and the two solve the maze.
    results = run_trials(coplay.parallel_env(), {"tilt_x": ScriptedHuman(patient), "tilt_y": ScriptedHuman("expert")},
                         6, seed=1)  # fmt: skip
    assert Summary.of(results).success_rate >= 0.5


def test_the_strategies_play_measurably_differently():
    speeds = {}
    for strategy in ("cautious", "steady", "hasty"):
        persona = Persona(name=strategy, reaction_delay=0.2, motor_noise=0.0, target_noise=0.0, strategy=strategy)
        paths = _ball_paths(persona, ScriptedHuman("expert"))
        speeds[strategy] = np.mean([np.hypot(p[:, 2], p[:, 3]).mean() for p in paths])
    assert speeds["cautious"] < 0.8 * speeds["steady"] and speeds["steady"] < 0.9 * speeds["hasty"], speeds


def test_bad_strategies_and_waiting_are_refused():
    with pytest.raises(ValueError, match="unknown strategy 'reckless'; known: steady, cautious, hasty, wide"):
        Persona(name="x", strategy="reckless")
    for bad in (-0.1, 1.0, float("nan")):
        with pytest.raises(ValueError, match="waits_for"):
            Persona(name="x", waits_for=bad)
