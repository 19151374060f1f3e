"""The eval-v1 suite: held out from training, a ladder that spans easy to hard, its files shipped and loadable."""

import dataclasses
import math
import tomllib
from importlib import resources

import numpy as np
import pytest

from coplay.benchmark.ladder import LADDER_TASK, expert_results, rank
from coplay.benchmark.suite import load_suite, suite_names
from coplay.core.errors import ConfigError
from coplay.env import SEATS, other_seat
from coplay.tasks import get_task
from partners import PERSONAS
from partners.adaptive import load_adaptive_personas

SUITE = load_suite("eval-v1")
NUMERIC_TRAITS = ("reaction_delay", "motor_noise", "target_noise", "steer", "anticipation")


def traits(persona):
    return dataclasses.astuple(dataclasses.replace(persona, name="", description=""))


def test_eval_v1_is_shipped_with_its_version_and_seed():
    assert "eval-v1" in suite_names()
    assert SUITE.name == "eval-v1" and SUITE.version == 1 and SUITE.seed == 16001 and SUITE.default_trials == 30
    for seat in SEATS:
        assert len(SUITE.members(seat)) >= 12
        assert sorted(m.rung for m in SUITE.members(seat)) == list(range(len(SUITE.members(seat))))


def training_personas():
    """Every person coplay trains with: the persona table, and each adaptive person as they start and end."""
    people = list(PERSONAS.values())
    for persona, learning in load_adaptive_personas().values():
        people.append(persona)
        if learning.practice is not None:
            people.append(dataclasses.replace(persona, **learning.practice.at(persona, 10**9)))
    return people


def test_the_suite_personas_are_not_training_personas_by_name_or_by_traits():
    held_out, trained_with = SUITE.personas(), training_personas()
    assert not set(held_out) & ({p.name for p in trained_with} | set(load_adaptive_personas()))
    trained = {traits(p) for p in trained_with}
    ranges = {t: (min(getattr(p, t) for p in trained_with), max(getattr(p, t) for p in trained_with))
              for t in (*NUMERIC_TRAITS, "waits_for")}  # fmt: skip
    strategies = {p.strategy for p in trained_with}
    for persona in held_out.values():
        assert traits(persona) not in trained, persona.name
        outside = [t for t, (low, high) in ranges.items() if not low <= getattr(persona, t) <= high]
        assert outside or persona.strategy not in strategies, f"{persona.name} recombines training traits"


def test_no_protocol_or_study_trains_with_a_suite_member():
    names = {m.name for seat in SEATS for m in SUITE.members(seat)}
    texts = [
        f.read_text() for f in resources.files("trainers").joinpath("protocols").iterdir() if f.name.endswith(".toml")
    ]
    studies = resources.files("coplay.analysis").joinpath("studies")
    texts += [f.read_text() for f in studies.iterdir() if f.name.endswith(".toml")]
    specs = {m.spec for seat in SEATS for m in SUITE.members(seat) if m.spec} | {
        str(m.file.name) for seat in SEATS for m in SUITE.members(seat) if m.file
    }
    for text in texts:
        for value in _strings(tomllib.loads(text)):
            assert not any(name in value for name in names | specs), value


def _strings(data):
    if isinstance(data, str):
        yield data
    elif isinstance(data, dict):
        for value in data.values():
            yield from _strings(value)
    elif isinstance(data, list):
        for value in data:
            yield from _strings(value)


def test_the_population_has_every_kind_of_partner_in_each_seat():
    for seat in SEATS:
        kinds = {m.kind for m in SUITE.members(seat)}
        assert kinds == {"persona", "strategy", "convention", "waypoint", "proxy", "learned"}
        strategies = {m.persona.strategy for m in SUITE.members(seat) if m.persona is not None}
        assert {"steady", "cautious", "hasty", "wide"} <= strategies


def test_every_member_builds_in_its_seat_from_the_shipped_files():
    config = get_task(LADDER_TASK).config
    for seat in SEATS:
        for member in SUITE.members(seat):
            if member.file is not None:
                assert member.file.is_file() and member.file.stat().st_size < 100_000, member.file
            partner = member.make(config, seat)
            partner.reset(seat, seed=0)
            action = partner.act(np.zeros(8, dtype=np.float32))
            assert action.shape == (1,) and np.isfinite(action).all()
            with pytest.raises(ConfigError, match=f"fills {seat}"):
                member.make(config, other_seat(seat))


def test_the_ladder_spans_from_easy_to_hard_in_each_seat():
    for seat in SEATS:
        successes = [m.expert_success for m in SUITE.members(seat)]
        assert successes == sorted(successes, reverse=True), "rung 0 is the easiest"
        assert successes[0] >= 0.85 and successes[-1] <= 0.4, successes
        assert all(0 <= s <= 1 for s in successes)


def test_the_stored_ladder_is_what_the_rule_measures():
    """Every member next to scripted:expert, on the suite's seed: the stored numbers and rungs come back."""
    for seat in SEATS:
        measured = []
        for member in SUITE.members(seat):
            success, score = expert_results(SUITE, member)
            assert success == pytest.approx(member.expert_success, abs=1e-4), (seat, member.name)
            assert score == pytest.approx(member.expert_score, abs=0.01), (seat, member.name)
            measured.append((member.name, success, score))
        assert rank(measured) == {m.name: m.rung for m in SUITE.members(seat)}


def test_rank_orders_by_success_then_score_then_name():
    assert rank([("b", 0.5, 10.0), ("a", 0.5, 10.0), ("c", 0.9, 1.0), ("d", 0.5, 20.0)]) == {
        "c": 0, "d": 1, "a": 2, "b": 3}  # fmt: skip


def test_unknown_suites_and_bad_suite_files_are_named(tmp_path):
    with pytest.raises(ConfigError, match="unknown suite 'eval-v0'; known: eval-v1"):
        load_suite("eval-v0")
    with pytest.raises(ConfigError, match="does not exist"):
        load_suite(tmp_path / "none.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nversion = 1\nseed = 1\ntrials = 2\n[[partners]]\nname = "p"\nkind = "ghost"\n')
    with pytest.raises(ConfigError, match="kind 'ghost'; the kinds are"):
        load_suite(bad)
    bad.write_text('name = "x"\nversion = 1\nseed = 1\ntrials = 2\n[personas.p]\nwobble = 1\n')
    with pytest.raises(ConfigError, match=r"unknown trait\(s\) \['wobble'\]"):
        load_suite(bad)
    bad.write_text('name = "x"\nversion = 1\nseed = 1\ntrials = 2\n[[partners]]\nname = "w"\nkind = "waypoint"\n')
    with pytest.raises(ConfigError, match="waypoint partner 'w' needs spec"):
        load_suite(bad)
    bad.write_text('name = "x"\nversion = 1\nseed = 1\ntrials = 2\n[[partners]]\nname = "w"\nkind = "waypoint"\n'
                   'spec = "waypoint"\nladder = {tilt_x = [0, 1.0]}\n')  # fmt: skip
    with pytest.raises(ConfigError, match=r"ladder.tilt_x must be \[rung, success, score\]"):
        load_suite(bad)
    bad.write_text('name = "x"\nversion = 1\ntrials = 2\n')
    with pytest.raises(ConfigError, match="missing 'seed'"):
        load_suite(bad)


def test_an_unmeasured_partner_fills_both_seats_unranked(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('name = "mine"\nversion = 1\nseed = 3\ntrials = 2\n'
                    '[[partners]]\nname = "wp"\nkind = "waypoint"\nspec = "waypoint:noise=0.5"\n')  # fmt: skip
    suite = load_suite(path)
    for seat in SEATS:
        (member,) = suite.members(seat)
        assert member.rung == -1 and math.isnan(member.expert_success)
