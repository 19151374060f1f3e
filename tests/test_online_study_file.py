"""The online study as data: the study file read and checked whole, questionnaire answers checked before they are
stored, and the assignment balanced and deterministic."""

import hashlib
import itertools
import math
import shutil
from collections import Counter
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from coplay.core.errors import ConfigError
from coplay.online.assignment import least_counted, order_name, williams_orders
from coplay.online.questions import AnswerError, question_from
from coplay.online.study_file import Study

DEMO = Path(__file__).resolve().parent.parent / "examples" / "online" / "demo"


def test_the_demo_study_reads_whole():
    study = Study.load(DEMO / "study.toml")
    assert study.name == "demo" and study.assignment == "between" and study.participants_wanted == 12
    assert [(c.name, c.partner, c.trials) for c in study.conditions] == [("expert", "scripted:expert", 6),
                                                                         ("novice", "scripted:novice", 6)]  # fmt: skip
    consent = study.pages["consent"]
    assert consent.sha256 == hashlib.sha256((DEMO / "consent.md").read_bytes()).hexdigest()
    workload, partner = study.questionnaires
    assert workload.after_blocks == (1,) and workload.at_end and len(workload.items) == 6  # the raw NASA-TLX
    assert [q.id for q in partner.items] == ["trust", "comments"]
    assert study.id_parameters[0] == "PROLIFIC_PID" and "{code}" in study.redirect
    assert study.hidden.action == "exclude" and study.disconnections.limit == 3


@pytest.fixture
def study_dir(tmp_path):
    folder = tmp_path / "study"
    shutil.copytree(DEMO, folder)
    return folder


def rewrite(folder, old, new):
    path = folder / "study.toml"
    text = path.read_text()
    assert old in text, old
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize(
    ("old", "new", "said"),
    [
        ('name = "demo"', 'name = "demo"\ncolour = "red"', r"\[study\]: unknown key\(s\) \['colour'\]; it takes"),
        (
            'partner = "scripted:expert"\nblocks',
            'partner = "scripted:expert"\nprotocol = "co-learning"\nblocks',
            "a partner or a protocol .* not both or neither",
        ),
        ("participants_per_condition = 6", "participants_per_condition = 0", "participants_per_condition: a whole"),
        (
            'assignment = "between"\nparticipants_per_condition = 6',
            'assignment = "within"\nparticipants_per_condition = 3',
            "2 conditions have 2 orders .* a multiple of 2, got 3",
        ),
        ("after_blocks = [1]", "after_blocks = [3]", r"names a block a condition does not have \(the fewest is 2\)"),
        (
            'redirect = "https://app.prolific.com/submissions/complete?cc={code}"',
            'redirect = "http://x.example/"',
            "redirect must be an https:// URL holding {code} once",
        ),
        ('id_parameters = ["PROLIFIC_PID"', 'id_parameters = ["PROLIFIC PID"', "id_parameters must be a list"),
        ('consent = "consent.md"', 'consent = "nowhere.md"', r"\[pages\] consent: 'nowhere.md': no such file"),
        ('consent = "consent.md"', 'consent = "../../etc/passwd"', "outside the study's folder"),
        ('action = "exclude"', 'action = "delete"', "action must be one of \\['mark', 'exclude'\\]"),
        ("points = 7", "points = 12", r"points must be a whole number in \[2, 11\]"),
        ("max_length = 2000", "max_length = 2000\nlow = 1", r"unknown key\(s\) \['low'\]; a text item takes"),
        ('template = "nasa-tlx"', 'template = "sus"', "template must be one of \\['nasa-tlx'\\]"),
        ("max_round_trip_ms = 250", "max_round_trip_ms = nan", "max_round_trip_ms: a finite number"),
        ("seed = 0", "seed = -1", r"seed: a whole number in \[0, 2147483647\]"),
    ],
)
def test_a_bad_study_file_is_refused_naming_what_is_wrong(study_dir, old, new, said):
    with pytest.raises(ConfigError, match=said):
        Study.load(rewrite(study_dir, old, new))


def test_an_unreadable_study_file_is_named(tmp_path):
    with pytest.raises(ConfigError, match="cannot read the study file"):
        Study.load(tmp_path / "none.toml")
    (tmp_path / "bad.toml").write_bytes(b"[study\nname=")
    with pytest.raises(ConfigError, match="not a TOML study file"):
        Study.load(tmp_path / "bad.toml")


def test_the_study_and_each_page_are_hashed_so_that_a_changed_page_is_a_new_version(study_dir):
    before = Study.load(study_dir / "study.toml")
    (study_dir / "consent.md").write_text("# Consent\n\nAnother text.\n")
    after = Study.load(study_dir / "study.toml")
    assert after.sha256 == before.sha256  # the study file is the same
    assert after.pages["consent"].sha256 != before.pages["consent"].sha256
    assert after.pages["debrief"].sha256 == before.pages["debrief"].sha256


# -- answers -------------------------------------------------------------------------------------------------------

ITEMS = [
    {"id": "likert", "kind": "likert", "prompt": "p", "points": 5, "anchors": ["no", "yes"]},
    {"id": "slider", "kind": "slider", "prompt": "p", "low": 0, "high": 100, "step": 5, "anchors": ["low", "high"]},
    {"id": "choice", "kind": "choice", "prompt": "p", "options": ["a", "b", "c"]},
    {"id": "multiple", "kind": "multiple", "prompt": "p", "options": ["a", "b", "c"], "fewest": 1, "most": 2},
    {"id": "number", "kind": "number", "prompt": "p", "low": 18, "high": 99, "whole": True},
    {"id": "text", "kind": "text", "prompt": "p", "max_length": 20},
]
JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-(10**20), 10**20) | st.floats() | st.text(max_size=40),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=5), inner, max_size=3),
    max_leaves=8,
)


@pytest.mark.parametrize("item", ITEMS, ids=[i["kind"] for i in ITEMS])
@given(answer=JSON)
def test_any_answer_is_stored_only_if_it_fits_its_item(item, answer):
    question = question_from(item, "test")
    try:
        value = question.check(answer)
    except AnswerError as error:
        assert str(error).startswith(f"{question.id}: ")
        return
    kind = question.kind
    if kind == "likert":
        assert isinstance(value, int) and 1 <= value <= 5
    elif kind == "slider":
        assert math.isfinite(value) and 0 <= value <= 100 and value % 5 == 0
    elif kind == "choice":
        assert value in ("a", "b", "c")
    elif kind == "multiple":
        assert 1 <= len(value) <= 2 and set(value) <= {"a", "b", "c"} and len(set(value)) == len(value)
    elif kind == "number":
        assert isinstance(value, int) and 18 <= value <= 99
    else:
        assert isinstance(value, str) and len(value) <= 20 and value.strip()


def test_answers_out_of_range_too_long_of_the_wrong_type_or_not_finite_are_refused():
    likert, slider, choice, multiple, number, text = (question_from(i, "test") for i in ITEMS)
    assert likert.check(3) == 3 and slider.check(35.0) == 35 and number.check(40) == 40
    assert multiple.check(["c", "a"]) == ["a", "c"]  # kept in the item's order
    for question, answer, said in [
        (likert, 6, "a point from 1 to 5"), (likert, True, "a whole number"), (likert, "3", "a whole number"),
        (slider, float("nan"), "not a finite number"), (slider, float("inf"), "not a finite number"),
        (slider, 33, "not on the slider's steps"), (slider, 105, "outside"), (choice, "d", "one of"),
        (multiple, ["a", "a"], "given twice"), (multiple, [], "between 1 and 2"), (multiple, "a", "a list"),
        (number, 17, "outside"), (number, 40.5, "a whole number"), (text, "x" * 21, "at most 20 characters"),
        (text, "a\x00b", "control characters"), (text, "   ", "an answer is required"), (text, None, "required"),
    ]:  # fmt: skip
        with pytest.raises(AnswerError, match=said):
            question.check(answer)


@pytest.mark.parametrize(
    ("item", "said"),
    [
        ({"id": "x", "kind": "radio", "prompt": "p"}, "kind must be one of"),
        ({"id": "Bad Id", "kind": "text", "prompt": "p"}, "id must be 1 to 64"),
        ({"id": "x", "kind": "likert", "prompt": "p", "points": 5, "anchors": ["one"]}, "anchors label"),
        (
            {"id": "x", "kind": "slider", "prompt": "p", "low": 0, "high": 10, "step": 3, "anchors": ["a", "b"]},
            "step must divide",
        ),
        ({"id": "x", "kind": "number", "prompt": "p", "low": 5, "high": 5}, "low must be below high"),
        ({"id": "x", "kind": "choice", "prompt": "p", "options": ["a", "a"]}, "two or more different"),
        ({"id": "x", "kind": "multiple", "prompt": "p", "options": ["a", "b"], "fewest": 3}, "fewest must be"),
        ({"id": "x", "kind": "text", "prompt": ""}, "prompt must be text"),
    ],
)
def test_a_bad_item_is_refused_naming_it(item, said):
    with pytest.raises(ConfigError, match=said):
        question_from(item, "study.toml item 1")


# -- assignment ----------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", range(1, 8))
def test_williams_orders_are_balanced_first_places_and_neighbours(n):
    orders = williams_orders(n)
    assert len(orders) == (n if n % 2 == 0 else 2 * n) or n == 1
    assert all(sorted(order) == list(range(n)) for order in orders)
    for place in range(n):
        assert len(set(Counter(order[place] for order in orders).values())) == 1  # each condition equally often
    pairs = Counter((a, b) for order in orders for a, b in itertools.pairwise(order))
    if n > 1:
        assert len(pairs) == n * (n - 1) and len(set(pairs.values())) == 1  # each follows each equally often


def test_the_least_counted_condition_is_chosen_and_ties_are_broken_by_seed_and_arrival():
    conditions = ["a", "b", "c"]
    assert least_counted(conditions, {"a": 2, "b": 1, "c": 2}, seed=0, arrival=9) == "b"
    picks = [least_counted(conditions, {}, seed=3, arrival=k) for k in range(300)]
    assert picks == [least_counted(conditions, {}, seed=3, arrival=k) for k in range(300)]  # deterministic
    assert set(picks) == set(conditions) and picks != [least_counted(conditions, {}, seed=4, arrival=k)
                                                       for k in range(300)]  # fmt: skip
    counted: Counter[str] = Counter()
    for arrival in range(30):  # each arrival counted as it is assigned: the groups stay within one of each other
        counted[least_counted(conditions, counted, seed=1, arrival=arrival)] += 1
        assert max(counted.values()) - min(counted.get(c, 0) for c in conditions) <= 1
    assert order_name((1, 0), ["expert", "novice"]) == "novice > expert"


SHIPPED = sorted(p for p in (Path(__file__).resolve().parent.parent / "examples" / "online").rglob("*.toml")
                 if "[study]" in p.read_text())  # the studies, not the protocol files beside them  # fmt: skip


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_every_shipped_study_loads_and_its_partners_and_agents_are_made(path):
    from types import SimpleNamespace

    from coplay.cli.serve_study import check_partners, study_options

    study = Study.load(path)
    check_partners(study, study_options(study, SimpleNamespace(out="unused", max_sessions=1, k_p=None)))
    assert study.conditions and all(c.trials >= 1 for c in study.conditions)
