"""coplay serve --study's pages in process (Starlette's test client): each participant is shown only their own step,
and every form, id and answer at the boundary is checked, a bad one refused with nothing stored."""

import datetime
import html
import json
import re
import shutil
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sqlalchemy import func, select, update
from starlette.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from coplay.cli.serve_study import study_options
from coplay.online.database import Answer, Event, Participant, StudyDatabase, TrialRow
from coplay.online.study_file import Study
from coplay.web.gate import AllowedHosts
from coplay.web.messages import CloseCode
from coplay.web.study_app import make_study_app
from coplay.web.study_server import StudyServer

DEMO = Path(__file__).resolve().parent.parent / "examples" / "online" / "demo"
HOSTS = AllowedHosts(frozenset({"testserver"}))


def served(folder: Path, edit=lambda text: text):
    """The demo study (edited) served in process: (client, study server)."""
    shutil.copytree(DEMO, folder / "study")
    path = folder / "study" / "study.toml"
    path.write_text(edit(path.read_text()))
    study = Study.load(path)
    options = study_options(study, SimpleNamespace(out=str(folder / "out"), max_sessions=4, k_p=None))
    options.out.mkdir(parents=True)
    db = StudyDatabase(f"sqlite:///{options.out / 'study.sqlite'}", name=study.name, sha256=study.sha256,
                       conditions=[c.name for c in study.conditions], assignment=study.assignment, seed=study.seed,
                       time_limit_minutes=study.time_limit_minutes)  # fmt: skip
    server = StudyServer(study, db, options)
    return TestClient(make_study_app(server, hosts=HOSTS, dashboard_key="the-key")), server


@pytest.fixture
def study(tmp_path):
    client, server = served(tmp_path)
    with client:
        yield client, server


def step_of(page: str) -> str | None:
    found = re.search(r'name="step" value="([^"]*)"', page)
    return None if found is None else found.group(1)


def rows(server, table):
    with server.db.session() as db:
        return db.execute(select(func.count()).select_from(table)).scalar_one()


def measure(client, participant):
    with client.websocket_connect(f"/p/{participant}/screen") as ws:
        while True:
            message = json.loads(ws.receive_text())
            if message["type"] == "measured":
                return message["round_trip_ms"]
            ws.send_text(json.dumps({"type": "pong", "id": message["id"], "t": time.time() * 1e3}))


def to_questionnaire(client, server, participant="P1"):
    """Walk ``participant`` to their first questionnaire (the practice and block 1 stored as played)."""
    assert client.get(f"/?PROLIFIC_PID={participant}", follow_redirects=False).status_code == 303
    measure(client, participant)
    for form in ({"step": "screening", "keys": "ArrowLeft,ArrowRight"}, {"step": "consent", "action": "agree",
                 "agree": "yes"}, {"step": "instructions"}):  # fmt: skip
        assert client.post(f"/p/{participant}", data=form, follow_redirects=False).status_code == 303
    row = server.db.participant(participant)
    server.db.store_trial(participant, condition="practice", kind="practice", number=0, recording="r",
                          recording_trial=0, score=1, success=False, complete=True)  # fmt: skip
    for number in range(3):
        server.db.store_trial(participant, condition=row.condition, kind="play", number=number, recording="r",
                              recording_trial=number + 1, score=5, success=True, complete=True)  # fmt: skip
    page = client.get(f"/p/{participant}").text
    assert step_of(page) == f"workload ({row.condition} block 1)"
    return page


def test_a_participant_goes_step_by_step_and_a_stale_replayed_or_forged_form_changes_nothing(study):
    client, server = study
    entered = client.get("/?PROLIFIC_PID=P1&STUDY_ID=s1&SESSION_ID=x", follow_redirects=False)
    assert entered.status_code == 303 and entered.headers["location"] == "/p/P1"
    assert step_of(client.get("/p/P1").text) == "screening"
    events = rows(server, Event)
    for form in ({"step": "consent", "action": "agree", "agree": "yes"}, {"step": "debrief", "action": "finish"},
                 {"step": "screening", "keys": "ArrowLeft,ArrowRight"}):  # fmt: skip
        # Out of turn, forged, or before the connection was measured: refused, nothing stored.
        answer = client.post("/p/P1", data=form)
        assert answer.status_code == 409, form
    assert rows(server, Event) == events and server.db.participant("P1").completion_code is None
    assert 0 < measure(client, "P1") < 1000
    assert client.post("/p/P1", data={"step": "screening", "keys": "ArrowLeft"}).status_code == 422  # one key only
    assert client.post("/p/P1", data={"step": "screening", "keys": "ArrowLeft,ArrowRight"},
                       follow_redirects=False).status_code == 303  # fmt: skip
    assert client.post("/p/P1", data={"step": "screening", "keys": "ArrowLeft,ArrowRight"}).status_code == 409
    assert client.post("/p/P1", data={"step": "consent", "action": "agree"}).status_code == 422  # box not ticked
    consent = client.post("/p/P1", data={"step": "consent", "action": "agree", "agree": "yes"})
    assert step_of(consent.text) == "instructions"
    kept = server.db.events("P1", "consented")
    assert kept == [{"page": server.study.pages["consent"].sha256}]  # the version of the page agreed to
    client.post("/p/P1", data={"step": "instructions"})
    play = client.get("/p/P1", follow_redirects=False)
    assert play.status_code == 303 and play.headers["location"] == "/s/P1~practice/tilt_y"
    page = client.get("/s/P1~practice/tilt_y").text
    assert '<meta name="coplay-next" content="/p/P1">' in page
    for elsewhere in ("/s/P1~expert/tilt_y", "/s/P1~practice/tilt_x", "/s/P2~practice/tilt_y"):
        assert client.get(elsewhere, follow_redirects=False).status_code in (303, 403)  # not their step, or theirs
    assert client.post("/p/P1", data={"step": "debrief", "action": "finish"}).status_code == 409  # still forged
    again = client.get("/?PROLIFIC_PID=P1", follow_redirects=False)  # coming back: the same participant, same place
    assert again.headers["location"] == "/p/P1" and server.db.participant("P1").arrival == 0


@given(participant=st.text(max_size=80))
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_any_participant_id_is_let_in_only_if_it_is_one(study, participant):
    client, server = study
    answer = client.get("/", params={"PROLIFIC_PID": participant}, follow_redirects=False)
    valid = re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}", participant) is not None
    assert answer.status_code == (303 if valid else 400)
    if valid:
        assert server.db.participant(participant) is not None
    with server.db.session() as db:
        ids = db.execute(select(Participant.id)).scalars().all()
    assert all(re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}", i) for i in ids)


def test_a_link_without_an_id_and_a_page_of_nobody_are_refused(study):
    client, server = study
    answer = client.get("/?STUDY_ID=s1")
    assert answer.status_code == 400 and "PROLIFIC_PID" in answer.text
    # Whether an id is a participant's is not told: a browser without its key is refused either way.
    assert client.get("/p/nobody").status_code == 403
    assert client.get("/p/..%2Fetc").status_code == 404
    assert rows(server, Participant) == 0


BAD_WORKLOAD = [
    ({"q_mental_demand": "nan"}, "not a finite number"),
    ({"q_mental_demand": "inf"}, "not a finite number"),
    ({"q_mental_demand": "1e999"}, "not a finite number"),
    ({"q_mental_demand": "105"}, "outside"),
    ({"q_mental_demand": "52"}, "not on the slider's steps"),
    ({"q_mental_demand": "much"}, "is not a number"),
    ({"q_mental_demand": ["50", "55"]}, "one answer is wanted"),
    ({"q_mental_demand": ""}, "an answer is required"),
]


@pytest.mark.parametrize(("bad", "said"), BAD_WORKLOAD)
def test_a_bad_answer_is_refused_by_name_and_no_answer_of_the_form_is_stored(study, bad, said):
    client, server = study
    page = to_questionnaire(client, server)
    items = re.findall(r'name="q_(\w+)"', page)
    form = {"step": step_of(page), **{f"q_{item}": "50" for item in items}, **bad}
    answer = client.post("/p/P1", data=form)
    assert answer.status_code == 422 and said in html.unescape(answer.text)
    assert rows(server, Answer) == 0
    assert step_of(answer.text) == step_of(page)  # the same questionnaire again, with what was given kept
    good = {**form, "q_mental_demand": "55"}
    assert client.post("/p/P1", data=good, follow_redirects=False).status_code == 303
    assert rows(server, Answer) == len(set(items))
    assert client.post("/p/P1", data=good).status_code == 409  # replayed: refused, nothing changed
    assert rows(server, Answer) == len(set(items))


@given(value=st.one_of(st.text(max_size=30), st.floats(allow_nan=True, allow_infinity=True).map(repr)))
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_whatever_a_slider_is_sent_only_a_value_on_its_grid_is_stored(tmp_path_factory, value):
    client, server = served(tmp_path_factory.mktemp("s"))
    with client:
        page = to_questionnaire(client, server)
        items = set(re.findall(r'name="q_(\w+)"', page))
        form = {"step": step_of(page), **{f"q_{item}": "50" for item in items}, "q_effort": value}
        answer = client.post("/p/P1", data=form, follow_redirects=False)
        stored = server.db.participant("P1") and [
            a.value["value"] for a in _answers(server) if a.item == "effort"]  # fmt: skip
        assert answer.status_code in (303, 422)
        if answer.status_code == 303:
            (number,) = stored
            assert 0 <= number <= 100 and number % 5 == 0
        else:
            assert stored == [] and rows(server, Answer) == 0


def _answers(server):
    with server.db.session() as db:
        return db.execute(select(Answer)).scalars().all()


def test_an_oversized_or_cross_site_form_is_refused_before_it_is_read(study):
    client, server = study
    to_questionnaire(client, server)
    assert client.post("/p/P1", data={"step": "x", "pad": "a" * 300_000}).status_code == 413
    assert client.post("/p/P1", data={"step": "x"}, headers={"origin": "https://evil.example"}).status_code == 403
    assert rows(server, Answer) == 0


def test_a_slow_connection_is_excluded_at_entry_with_its_reason_and_kept(study):
    client, server = study
    client.get("/?PROLIFIC_PID=P9")
    server.db.record_event("P9", "round_trip", {"median_ms": 900.0, "samples_ms": [900.0]})
    answer = client.post("/p/P9", data={"step": "screening", "keys": "ArrowLeft,ArrowRight"})
    assert answer.status_code == 200 and "900 ms" in answer.text and "250 ms" in answer.text
    row = server.db.participant("P9")
    assert row.state == "excluded" and "round trip of 900 ms" in row.reason
    assert (
        server.db.events("P9", "screened") == []
        and server.db.events("P9", "screening_failed")[0]["round_trip_ms"] == 900
    )
    assert client.get("/?PROLIFIC_PID=P9", follow_redirects=True).status_code == 200  # still told, never let on
    assert server.db.participant("P9").state == "excluded"


def test_declining_consent_ends_the_participant_as_left_and_the_time_limit_as_timed_out(study):
    client, server = study
    for participant in ("A1", "A2"):
        client.get(f"/?PROLIFIC_PID={participant}")
        measure(client, participant)
        client.post(f"/p/{participant}", data={"step": "screening", "keys": "ArrowLeft,ArrowRight"})
    left = client.post("/p/A1", data={"step": "consent", "action": "decline"})
    assert "You have left the study" in left.text and server.db.participant("A1").state == "left"
    with server.db.session() as db:
        db.execute(update(Participant).where(Participant.id == "A2").values(
            arrived_at=datetime.datetime.now(datetime.UTC) - datetime.timedelta(minutes=16)))  # fmt: skip
    late = client.get("/p/A2")
    assert "The time for this study is over" in late.text
    row = server.db.participant("A2")
    assert row.state == "timed_out" and "15 min" in row.reason


def test_the_dashboard_needs_its_key_shows_everyone_and_closes_the_study(study):
    client, server = study
    client.get("/?PROLIFIC_PID=D1")
    assert client.get("/dashboard").status_code == 403
    assert client.get("/dashboard?key=wrong").status_code == 403
    board = client.get("/dashboard?key=the-key")
    assert board.status_code == 200 and "D1" in board.text and "screening" in board.text and ": open" in board.text
    assert client.post("/dashboard/close", data={"key": "nope"}).status_code == 403 and server.db.is_open()
    closed = client.post("/dashboard/close", data={"key": "the-key"})
    assert ": closed" in closed.text and not server.db.is_open()
    assert "The study is closed" in client.get("/?PROLIFIC_PID=D2").text
    assert server.db.participant("D2") is None
    assert client.get("/?PROLIFIC_PID=D1", follow_redirects=False).status_code == 303  # one already in goes on


def test_a_study_with_the_participants_it_wants_lets_no_one_else_in(tmp_path):
    client, server = served(tmp_path, lambda text: text.replace("participants_per_condition = 6",
                                                                "participants_per_condition = 1"))  # fmt: skip
    with client:
        for participant in ("F1", "F2"):
            assert client.get(f"/?PROLIFIC_PID={participant}", follow_redirects=False).status_code == 303
        # Arrivals who have not passed the entry check hold no place (a script's arrivals do not fill the study).
        assert client.get("/?PROLIFIC_PID=X1", follow_redirects=False).status_code == 303
        for participant in ("F1", "F2"):
            measure(client, participant)
            client.post(f"/p/{participant}", data={"step": "screening", "keys": "ArrowLeft,ArrowRight"})
        assert "The study is full" in client.get("/?PROLIFIC_PID=F3").text
        server.end("F1", "left", "declined consent")  # a drop-out frees a place
        assert client.get("/?PROLIFIC_PID=F3", follow_redirects=False).status_code == 303


class FakeSession:
    """What the rules read of a game session: its id, its seats' phases and link faults, its recording, its plan's
    other seat."""

    def __init__(self, sid, record, phase="playing"):
        self.id, self.phase, self.dropped = sid, phase, False
        self.live = SimpleNamespace(record=record)
        self.plan = SimpleNamespace(other_seat="tilt_x")
        self.stop = threading.Event()
        self.sent = []
        self.seats = SimpleNamespace(of=lambda seat: SimpleNamespace(phase=self.phase),
                                     fault=lambda: "disconnected" if self.dropped else None)  # fmt: skip

    def send_pages_on(self, code):
        self.sent.append(code)


def test_time_hidden_during_trials_excludes_and_disconnections_mark_by_the_study_rules(tmp_path):
    client, server = served(tmp_path)  # hidden 10 s: exclude; 3 disconnections: mark
    with client:
        for participant in ("H1", "D1"):
            client.get(f"/?PROLIFIC_PID={participant}")
        hidden = FakeSession("H1~practice", tmp_path / "none")
        server.visibility(hidden, "tilt_y", True)
        server.visibility(hidden, "tilt_y", False)  # a blink: well under the limit
        # Their step is the screening, not this game: the page is sent on to it, and the session is not stopped.
        assert server.trial_ended(hidden, {"trial": 0}) == CloseCode.NEXT and not hidden.stop.is_set()
        assert server.db.participant("H1").state == "arrived"
        hidden.phase = "waiting"
        server.visibility(hidden, "tilt_y", True)  # hidden between trials: not counted
        hidden.phase = "playing"
        server.visibility(hidden, "tilt_y", False)
        server.visibility(hidden, "tilt_y", True)
        server._hidden_since[hidden.id] -= 11.0  # 11 s away from a trial
        assert server.trial_ended(hidden, {"trial": 1}) == CloseCode.NEXT and hidden.stop.is_set()
        row = server.db.participant("H1")
        assert row.state == "excluded" and row.reason.startswith("hidden: the page hidden for 11")
        assert len(server.db.events("H1", "hidden")) == 2  # each trial's time away, kept
        dropped = FakeSession("D1~practice", tmp_path / "none")
        dropped.dropped = True
        for trial in range(4):
            server.trial_ended(dropped, {"trial": trial})
            flags = server.db.participant("D1").flags
            assert flags == ([] if trial < 2 else ["disconnected: 3 disconnections during trials"])  # marked once
        assert server.db.participant("D1").state == "arrived"  # marked, not excluded: they go on


def test_serving_a_study_into_a_folder_that_holds_it_needs_resume(tmp_path, capsys):
    from coplay.cli import main

    client, _ = served(tmp_path)  # leaves tmp_path/out/study.sqlite
    code = main(["serve", "--study", str(tmp_path / "study" / "study.toml"), "--out", str(tmp_path / "out"),
                 "--port", "0"])  # fmt: skip
    assert code != 0 and "continue it with --resume" in capsys.readouterr().err


def test_only_the_browser_that_entered_acts_for_a_participant_and_the_recruitment_link_moves_it(study):
    client, server = study
    assert client.get("/?PROLIFIC_PID=K1&STUDY_ID=s1&SESSION_ID=secret1", follow_redirects=False).status_code == 303
    measure(client, "K1")
    with TestClient(client.app) as stranger:  # knows the id, not the key
        for answer in (stranger.get("/p/K1"), stranger.post("/p/K1", data={"step": "screening", "keys": "x"}),
                       stranger.get("/s/K1~practice/tilt_y", follow_redirects=False)):  # fmt: skip
            assert answer.status_code == 403 and "recruitment site" in html.unescape(answer.text)
        with pytest.raises(WebSocketDisconnect), stranger.websocket_connect("/p/K1/screen") as ws:
            ws.receive_text()
        with pytest.raises(WebSocketDisconnect) as closed, stranger.websocket_connect("/ws/K1~practice/tilt_y") as ws:
            ws.receive_text()
        assert closed.value.code == int(CloseCode.UNKNOWN)
        # The id alone, or with another session id, does not move the participant to this browser...
        for link in ("/?PROLIFIC_PID=K1", "/?PROLIFIC_PID=K1&STUDY_ID=s1&SESSION_ID=guess"):
            answer = stranger.get(link, follow_redirects=False)
            assert answer.status_code == 400 and "from another browser" in answer.text
        assert len(server.db.events("K1", "bound")) == 1
        # ... the whole link does (the person in a new browser), and the first browser no longer acts for them.
        moved = stranger.get("/?PROLIFIC_PID=K1&STUDY_ID=s1&SESSION_ID=secret1")
        assert moved.status_code == 200 and step_of(moved.text) == "screening"
    assert client.get("/p/K1").status_code == 403
    assert server.db.events("K1", "bound") == [{"again": False}, {"again": True}]
    assert server.db.participant("K1").arrival == 0  # the same participant, the same place


def test_trials_a_resumed_run_plays_again_are_stored_once_each_and_the_earlier_ones_kept_superseded(tmp_path):
    from coplay.core.config import preset
    from coplay.env import MazeEnv
    from coplay.play import iter_trials
    from coplay.play.recording import Recorder
    from partners.registry import make_partner

    client, server = served(tmp_path)
    with client:
        client.get("/?PROLIFIC_PID=R1")
        config = preset("paper", max_frames=5)
        env = MazeEnv(config)
        seats = {seat: make_partner("zero", config, seat=seat) for seat in ("tilt_x", "tilt_y")}
        record = server.options.out / "R1" / "practice" / "recording"
        recorder = Recorder(record, config=config, partners=seats, participant="R1")
        session = FakeSession("R1~practice", record)
        for _ in iter_trials(env, seats, 3, recorder=recorder, seed=7, step=4):
            server.store_trials(session)  # as each trial ended, before a kill
        # The resumed run's checkpoint had seen only the first: it plays run trials 1 and 2 of the step again.
        recorder.allow_replay(lambda seed, run_trial, step: run_trial >= 1)
        for _ in iter_trials(env, seats, 2, recorder=recorder, seed=7, step=4, first_trial=1):
            server.store_trials(session)
        with server.db.session() as db:
            mine = select(TrialRow.recording_trial, TrialRow.number, TrialRow.complete).where(
                TrialRow.participant == "R1"
            )
            stored = db.execute(mine.order_by(TrialRow.recording_trial)).all()
        assert [tuple(r) for r in stored] == [(0, 0, True), (1, 1, False), (2, 2, False), (3, 1, True), (4, 2, True)]
        assert [e["recording_trial"] for e in server.db.events("R1", "superseded")] == [1, 2]
        server.store_trials(session)  # again: nothing changes
        assert len(server.db.events("R1", "superseded")) == 2


def test_pongs_sent_before_their_pings_measure_nothing(study):
    client, server = study
    client.get("/?PROLIFIC_PID=Q1")
    with client.websocket_connect("/p/Q1/screen") as ws:  # answers at once, to ids it guesses, never to a ping
        for guess in range(1, 11):
            ws.send_text(json.dumps({"type": "pong", "id": guess, "t": time.time() * 1e3}))
        with pytest.raises(WebSocketDisconnect) as closed:
            while True:
                assert json.loads(ws.receive_text())["type"] == "ping"
    assert "too few pings" in closed.value.reason and server.db.events("Q1", "round_trip") == []
