"""The online study's database on a real SQLite file: assignment balanced under concurrent arrivals, a returning
participant continuing, nothing acknowledged lost to a killed process, bad input refused with nothing stored."""

import os
import signal
import subprocess
import sys
import uuid
from collections import Counter

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sqlalchemy import func, select

from coplay.online.database import Answer, Event, Participant, StudyClosed, StudyDatabase, StudyDataError
from tests.postgres import fresh_database, postgres_server


@pytest.fixture(scope="module")
def postgres():
    with postgres_server() as url:
        yield url


@pytest.fixture(params=["sqlite", "postgresql"])
def url(request, tmp_path):
    """An empty database: an SQLite file, or a new database on a real PostgreSQL server."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'study.sqlite'}"
    return fresh_database(request.getfixturevalue("postgres"), f"t{uuid.uuid4().hex[:12]}")


def database(url, **kwargs):
    options = {"name": "demo", "sha256": "a" * 64, "conditions": ["expert", "novice"], "seed": 0, **kwargs}
    if not isinstance(url, str):  # a folder: its SQLite file
        url = f"sqlite:///{url / 'study.sqlite'}"
    return StudyDatabase(url, **options)


def test_arrivals_are_assigned_balanced_and_a_returning_participant_continues(url):
    db = database(url)
    rows = [db.arrive(f"P{k}", {"STUDY_ID": "s1"}) for k in range(10)]
    assert [r.arrival for r in rows] == list(range(10))
    assert Counter(r.condition for r in rows) == {"expert": 5, "novice": 5}
    db.store_trial("P3", condition=rows[3].condition, kind="play", number=0, recording="P3/recording",
                   recording_trial=0, score=12, success=True, complete=True)  # fmt: skip
    again = database(url).arrive("P3")  # a new process, the same file
    assert (again.condition, again.arrival, again.trial, again.recruitment) == (
        rows[3].condition,
        3,
        1,
        {"STUDY_ID": "s1"},
    )


def test_drop_outs_do_not_unbalance_the_study(url):
    db = database(url, time_limit_minutes=30)
    first = [db.arrive(f"P{k}") for k in range(4)]
    for row in first:
        if row.condition == "expert":
            db.end(row.id, "left", "closed the tab")  # both expert participants leave
    later = [db.arrive(f"Q{k}") for k in range(2)]
    assert [r.condition for r in later] == ["expert", "expert"]
    left = db.participant(next(r.id for r in first if r.condition == "expert"))
    assert left.state == "left" and left.reason == "closed the tab"  # kept, with why


def test_within_subjects_each_participant_gets_a_balanced_order(url):
    db = database(url, conditions=["a", "b", "c"], assignment="within")
    rows = [db.arrive(f"P{k}") for k in range(12)]
    assert Counter(r.condition for r in rows) == {name: 2 for name in {r.condition for r in rows}}
    assert len({r.condition for r in rows}) == 6 and all(sorted(r.order) == ["a", "b", "c"] for r in rows)


ARRIVE = """
import sys
from coplay.online.database import StudyDatabase
db = StudyDatabase(sys.argv[1], name="demo", sha256="a" * 64, conditions=["expert", "novice"])
for k in range(int(sys.argv[3])):
    db.arrive(f"{sys.argv[2]}{k}")
"""


@pytest.mark.timeout(120)
def test_concurrent_arrivals_in_separate_processes_are_counted_one_after_the_other(url):
    database(url)
    children = [subprocess.Popen([sys.executable, "-c", ARRIVE, url, name, "15"]) for name in ("A", "B", "C", "D")]
    assert [child.wait(100) for child in children] == [0, 0, 0, 0]
    with database(url).session() as db:
        rows = db.execute(select(Participant.arrival, Participant.condition)).all()
    assert sorted(a for a, _ in rows) == list(range(60))  # no arrival number twice
    assert Counter(c for _, c in rows) == {"expert": 30, "novice": 30}


ANSWER = """
import sys
from coplay.online.database import StudyDatabase
db = StudyDatabase(sys.argv[1], name="demo", sha256="a" * 64, conditions=["expert", "novice"])
db.arrive("P1")
for k in range(100000):
    db.store_answer("P1", "workload", "end", f"item{k}", k)
    print(k, flush=True)  # acknowledged: the commit returned
"""


@pytest.mark.timeout(120)
def test_a_killed_server_loses_no_answer_it_acknowledged(url):
    database(url)
    child = subprocess.Popen([sys.executable, "-c", ANSWER, url], stdout=subprocess.PIPE, text=True)
    acknowledged = [int(child.stdout.readline()) for _ in range(40)]
    os.kill(child.pid, signal.SIGKILL)
    child.wait()
    with database(url).session() as db:
        kept = {row.item for row in db.execute(select(Answer)).scalars()}
    assert {f"item{k}" for k in acknowledged} <= kept


@given(st.text(max_size=80) | st.integers() | st.none())
@settings(max_examples=200, deadline=None)
def test_a_bad_participant_id_is_refused_and_nothing_stored(tmp_path_factory, participant):
    db = database(tmp_path_factory.mktemp("ids"))
    good = isinstance(participant, str) and 0 < len(participant) <= 64 and participant[0].isascii() and (
        participant[0].isalnum()) and all(c.isascii() and (c.isalnum() or c in "_.-") for c in participant)  # fmt: skip
    if good:
        assert db.arrive(participant).id == participant
        return
    with pytest.raises(StudyDataError, match="a participant id is 1 to 64"):
        db.arrive(participant)
    with db.session() as session:
        assert session.execute(select(func.count()).select_from(Participant)).scalar_one() == 0


def test_completion_codes_are_earned_once_and_refused_otherwise(url):
    db = database(url)
    db.arrive("P1")
    db.arrive("P2")
    with pytest.raises(StudyDataError, match="has played 0 of 2 trials"):
        db.complete("P1", trials_wanted=2)  # a forged completion request
    for number in range(2):
        db.store_trial("P1", condition="x", kind="play", number=number, recording="r", recording_trial=number,
                       score=1, success=True, complete=True)  # fmt: skip
    code = db.complete("P1", trials_wanted=2)
    assert len(code) == 10 and db.complete("P1", trials_wanted=2) == code  # asked again: the same code
    db.end("P2", "excluded", "tab hidden 12 s in trial 3")
    with pytest.raises(StudyDataError, match="ended as excluded"):
        db.complete("P2", trials_wanted=0)
    with pytest.raises(StudyDataError, match="no participant 'P9'"):
        db.complete("P9", trials_wanted=0)


def test_answers_stand_and_events_must_be_finite(url):
    db = database(url)
    db.arrive("P1")
    db.store_answer("P1", "workload", "end", "effort", 55)
    db.store_answer("P1", "workload", "end", "effort", 55)  # the page sent it twice: one row
    with pytest.raises(StudyDataError, match="already answered"):
        db.store_answer("P1", "workload", "end", "effort", 60)
    db.store_answer("P1", "workload", "block 1", "effort", 60)  # another occasion
    with pytest.raises(StudyDataError, match="finite JSON"):
        db.record_event("P1", "ping", {"rtt_ms": float("nan")})
    with pytest.raises(StudyDataError, match="kind is 1 to 32"):
        db.record_event("P1", "Ping!", {})
    db.record_event("P1", "page", {"page": "consent", "sha256": "b" * 64})
    with db.session() as session:
        assert session.execute(select(func.count()).select_from(Answer)).scalar_one() == 2
        kinds = [e.kind for e in session.execute(select(Event).order_by(Event.id)).scalars()]
    assert kinds == ["assigned", "page"]


def test_a_closed_study_lets_nobody_new_in_and_another_version_of_the_file_is_refused(url):
    db = database(url)
    db.arrive("P1")
    db.close_study()
    with pytest.raises(StudyClosed):
        db.arrive("P2")
    assert db.arrive("P1").id == "P1"  # a returning participant still gets in
    with pytest.raises(StudyDataError, match="from another version of its file"):
        database(url, sha256="b" * 64)


def test_the_export_keeps_everyone_flags_the_excluded_and_reads_back(tmp_path, capsys):
    import json

    import pandas as pd

    from coplay.cli import main

    db = database(tmp_path)
    for k in range(4):
        db.arrive(f"P{k}", {"STUDY_ID": "s1", "SESSION_ID": f"x{k}"})
        db.record_event(f"P{k}", "consented", {"page": "c" * 64})
    db.store_trial("P0", condition="expert", kind="play", number=0, recording="P0/recording", recording_trial=0,
                   score=17, success=True, complete=True)  # fmt: skip
    db.store_answer("P0", "partner", "end", "trust", 6)
    db.store_answer("P0", "partner", "end", "comments", 'steady, "quick"\nand kind')
    db.complete("P0", trials_wanted=1)
    db.end("P1", "excluded", "tab hidden 12 s in trial 3")
    db.mark("P2", "disconnected 3 times")
    db.end("P3", "left", "closed the page")
    assert main(["study-data", str(tmp_path), "--export", str(tmp_path / "export")]) == 0
    said = json.loads(capsys.readouterr().out)
    assert said["rows"] == {"participants": 4, "trials": 1, "answers": 2, "events": 12}
    people = pd.read_parquet(tmp_path / "export" / "participants.parquet").set_index("participant")
    assert list(people.index) == ["P0", "P1", "P2", "P3"]  # nobody left out
    assert people.loc["P1", "flagged"] and people.loc["P2", "flagged"] and not people.loc["P0", "flagged"]
    assert people.loc["P1", "reason"] == "tab hidden 12 s in trial 3" and people.loc["P3", "state"] == "left"
    assert people.loc["P2", "recruitment_SESSION_ID"] == "x2" and len(people.loc["P0", "completion_code"]) == 10
    answers = pd.read_csv(tmp_path / "export" / "answers.csv")
    assert [json.loads(v) for v in answers["value"]] == [6, 'steady, "quick"\nand kind']  # CSV keeps the text whole
    sheet = json.loads((tmp_path / "export" / "datasheet.json").read_text())
    assert sheet["exclusions_by_reason"] == {"tab hidden 12 s in trial 3": 1}
    assert (
        sheet["page_versions_shown"] == {"consent": ["c" * 64]} and sheet["studies"][0]["study_file_sha256"] == "a" * 64
    )
    assert main(["study-data", str(tmp_path / "none"), "--export", str(tmp_path / "x")]) == 2
    assert "no study.sqlite" in capsys.readouterr().err
