"""coplay serve --study end to end: twelve bots walk the short co-learning study's whole path over HTTP and the
game's WebSocket, the server is SIGKILLed in the middle and started again with --resume, and every row in the
database is the recording's and every status a bot was sent is stored; a study through nginx under a root path;
and two processes on one PostgreSQL behind nginx, one of them killed mid-study."""

import asyncio
import shutil
import signal
import sqlite3
import urllib.request
from collections import Counter
from pathlib import Path

import pandas as pd
import pytest

from coplay.analysis.report import build_report
from coplay.cli import main
from coplay.online.study_file import Study
from coplay.play.recording import load
from coplay.play.trial_journal import read_journal
from coplay.web.study_bots import StudyBot
from tests.browser import Server
from tests.proxy import documented_site, free_port, nginx, upstream_port

EXAMPLES = Path(__file__).resolve().parent.parent / "examples" / "online"


def played_rows(database: Path) -> int:
    if not database.exists():
        return 0
    with sqlite3.connect(database, timeout=10) as db:
        return db.execute("select count(*) from trials where kind = 'play' and complete").fetchone()[0]


@pytest.mark.timeout(600)
def test_twelve_bots_play_the_short_co_learning_study_through_a_kill_and_resume(tmp_path, capsys):
    folder = tmp_path / "study"
    shutil.copytree(EXAMPLES / "co-learning", folder)
    study = Study.load(folder / "short.toml")
    out = tmp_path / "out"
    first = Server(out, "--study", str(folder / "short.toml"))
    servers = [first]
    bots = [StudyBot(first.url, study, f"bot{k:02d}", persona=f"P{1 + k % 7}", seed=k,
                     recruitment={"STUDY_ID": "short", "SESSION_ID": f"s{k}"}) for k in range(12)]  # fmt: skip

    async def run() -> list:
        playing = asyncio.gather(*(bot.run() for bot in bots))
        # A third of the way in, while a trial is being played (its journal open): killed mid-study, mid-trial.
        while played_rows(out / "study.sqlite") < 20 or not any(out.glob("*/*/recording/trial_*.journal")):
            await asyncio.sleep(0.05)
        first.stop(signal.SIGKILL)
        before = {bot.participant: list(bot.report.trials) for bot in bots}
        servers.append(
            Server(
                out, "--study", str(folder / "short.toml"), "--resume", "--port", first.url.split(":")[-1].strip("/")
            )
        )
        return [await playing, before]

    try:
        reports, before_kill = asyncio.run(asyncio.wait_for(run(), 500))
    finally:
        for server in servers:
            server.stop()
    assert all(r.ended == "completed" and r.code for r in reports), [(r.participant, r.ended) for r in reports]
    assert main(["study-data", str(out), "--export", str(tmp_path / "export")]) == 0
    capsys.readouterr()
    people = pd.read_parquet(tmp_path / "export" / "participants.parquet")
    trials = pd.read_parquet(tmp_path / "export" / "trials.parquet")
    events = pd.read_parquet(tmp_path / "export" / "events.parquet")
    answers = pd.read_parquet(tmp_path / "export" / "answers.parquet")
    assert len(people) == 12 and set(people["state"]) == {"completed"}
    assert Counter(people["condition"]) == {"learning": 6, "frozen": 6}  # balanced by arrival, kill or no kill
    assert Counter(events[events["kind"] == "assigned"]["participant"]) == {f"bot{k:02d}": 1 for k in range(12)}
    codes = {r.participant: r.code for r in reports}
    assert dict(zip(people["participant"], people["completion_code"], strict=True)) == codes
    assert all(r.redirect == f"https://app.prolific.com/submissions/complete?cc={r.code}" for r in reports)
    wanted = {"learning": 5, "frozen": 4}
    for person in people.itertuples():
        mine = trials[trials["participant"] == person.participant]
        whole = mine[mine["complete"]]
        play = whole[whole["kind"] == "play"]
        assert list(play["number"]) == list(range(wanted[person.condition])), person.participant  # each once
        assert set(play["condition"]) == {person.condition}  # the returning bot went on in its condition
        assert len(whole[whole["kind"] == "practice"]) == 1
        cut = mine[~mine["complete"]]
        for row in cut.itertuples():  # a trial the kill cut is kept, and the same number played again after it
            again = whole[(whole["number"] == row.number) & (whole["kind"] == row.kind)]
            assert len(again) == 1 and again["recording_trial"].iloc[0] > row.recording_trial
        occasions = set(answers[answers["participant"] == person.participant]["occasion"])
        assert occasions == {f"{person.condition} block 1", "end"}
    assert not trials["complete"].all()  # the kill cut at least one trial (it came while one was played)
    for row in trials.itertuples():  # every row is the trial its recording holds
        recorded = load(out / row.recording).trials[row.recording_trial]
        assert recorded.complete == row.complete
        if row.complete:
            assert (recorded.entry["score"], recorded.entry["success"]) == (row.score, row.success)
    page = build_report(out)  # the report is made from what the bots left
    assert "Online study co-learning-short" in page and "<img" in page and "C(condition)[T.learning]" in page
    for participant, statuses in before_kill.items():  # nothing the server acknowledged before the kill is lost
        mine = trials[(trials["participant"] == participant) & trials["complete"]]
        for status in statuses:
            kind = "practice" if status["part"] == "practice" else "play"
            stored = mine[(mine["condition"] == status["part"]) & (mine["kind"] == kind)]
            assert status["score"] in list(stored["score"]), (participant, status)


@pytest.mark.timeout(300)
def test_two_bots_walk_a_study_through_nginx_under_a_root_path_with_the_token(tmp_path):
    folder = tmp_path / "study"
    shutil.copytree(EXAMPLES / "demo", folder)
    path = folder / "study.toml"
    path.write_text(path.read_text().replace("max_frames = 100", "max_frames = 10")
                    .replace("trials_per_block = 3", "trials_per_block = 1"))  # fmt: skip
    listen = free_port()
    public = f"http://127.0.0.1:{listen}/maze/"
    with Server(tmp_path / "out", "--study", str(path), "--public-url", public, "--forwarded-allow-ips",
                "127.0.0.1") as server:  # fmt: skip
        assert server.url.startswith(public + "?token=")
        site = documented_site("serve.md", "nginx", listen, {"127.0.0.1:8000": upstream_port(server)})
        with nginx(tmp_path / "nginx", site, listen):
            study = Study.load(path)
            bots = [StudyBot(server.url, study, f"web{k}", seed=k) for k in range(2)]

            async def walk() -> list:
                return await asyncio.wait_for(asyncio.gather(*(bot.run() for bot in bots)), 240)

            reports = asyncio.run(walk())
            refused = asyncio.run(StudyBot(public, study, "nobody").run())  # no token: refused at the door
    assert [r.ended for r in reports] == ["completed", "completed"]
    assert [len(r.trials) for r in reports] == [3, 3]
    assert refused.ended != "completed" and refused.steps == []


@pytest.mark.timeout(600)
def test_two_processes_on_one_postgresql_behind_nginx_and_one_killed_mid_study(tmp_path, monkeypatch):
    from sqlalchemy import create_engine, text

    from tests.postgres import fresh_database, postgres_server

    folder = tmp_path / "study"
    shutil.copytree(EXAMPLES / "co-learning", folder)
    study = Study.load(folder / "short.toml")
    token, key = "a-token-of-the-two-processes", "a-dashboard-key-of-the-two"
    monkeypatch.setenv("COPLAY_TOKEN", token)
    monkeypatch.setenv("COPLAY_DASHBOARD_KEY", key)
    listen, ports = free_port(), [free_port(), free_port()]
    public = f"http://127.0.0.1:{listen}/study/"
    site = documented_site("online-study.md", "nginx study", listen,
                           {"127.0.0.1:8001": ports[0], "127.0.0.1:8002": ports[1]})  # fmt: skip
    with postgres_server() as server_url:
        url = fresh_database(server_url, "twoprocesses")
        engine = create_engine(url)

        def played() -> int:
            with engine.connect() as db:
                return db.execute(text("select count(*) from trials where kind = 'play' and complete")).scalar_one()

        servers = [Server(tmp_path / "out", "--study", str(folder / "short.toml"), "--db", url, "--resume",
                          "--port", str(port), "--public-url", public, "--forwarded-allow-ips", "127.0.0.1")
                   for port in ports]  # fmt: skip
        try:
            with nginx(tmp_path / "nginx", site, listen):
                assert servers[0].url == servers[1].url == f"{public}?token={token}"
                bots = [StudyBot(servers[0].url, study, f"pg{k:02d}", persona=f"P{1 + k % 7}", seed=k)
                        for k in range(6)]  # fmt: skip

                async def run() -> list:
                    playing = asyncio.gather(*(bot.run() for bot in bots))

                    def mid_trial_on_the_first() -> bool:
                        """A play trial of one of the first process's participants has frames journalled, and is
                        not yet written."""
                        mine = {line.split("session ")[1].split("~")[0] for line in servers[0].stderr
                                if "session pg" in line}  # fmt: skip
                        for path in (tmp_path / "out").glob("*/*/recording/*.journal"):
                            participant, part = path.parts[-4], path.parts[-3]
                            trial = read_journal(path) if participant in mine and part != "practice" else None
                            if trial and trial.frames and not path.with_suffix(".parquet").exists():
                                return True
                        return False

                    first = servers[0].process
                    deadline = asyncio.get_running_loop().time() + 300
                    while True:
                        await asyncio.sleep(0.05)
                        assert asyncio.get_running_loop().time() < deadline, "no play trial of the first process's"
                        if played() < 8 or not mid_trial_on_the_first():
                            continue
                        # Seen mid-trial: now frozen, so that what it records cannot change between the second
                        # look and the kill (the trial may have ended since the first).
                        first.send_signal(signal.SIGSTOP)
                        if mid_trial_on_the_first():
                            break
                        first.send_signal(signal.SIGCONT)
                    servers[0].stop(signal.SIGKILL)  # one process dies mid-study, mid-trial
                    return await asyncio.wait_for(playing, 400)

                reports = asyncio.run(run())
                board = urllib.request.urlopen(f"{public}dashboard?token={token}&key={key}", timeout=30).read()
        finally:
            for server in servers:
                server.stop()
        with engine.connect() as db:
            people = db.execute(text("select id, condition, state from participants")).all()
            trials = db.execute(text("select participant, number, complete from trials where kind = 'play'")).all()
        engine.dispose()
    assert [r.ended for r in reports] == ["completed"] * 6
    assert Counter(condition for _, condition, _ in people) == {"learning": 3, "frozen": 3}
    served = [{line.split("session ")[1].split("~")[0] for line in s.stderr if "session pg" in line} for s in servers]
    assert served[1] - served[0] and served[0] & served[1]  # each process had its own; the killed one's went on
    wanted = {"learning": 5, "frozen": 4}
    for participant, condition, _ in people:
        numbers = sorted(n for p, n, complete in trials if p == participant and complete)
        assert numbers == list(range(wanted[condition])), participant  # each trial once, the cut one played again
    assert any(not complete for _, _, complete in trials)
    assert b"pg05" in board  # either process's dashboard, with the one key
