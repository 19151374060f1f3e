"""``coplay serve --workers``: the front hands each connection to the worker that holds its session, and a killed
worker's sessions go on in another, the trial the kill cut recorded cut short (from its journal) and played again."""

import asyncio
import os
import re
import signal
import socket
import time
import urllib.request
from collections import Counter
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from coplay.core.config import MazeConfig
from coplay.play.recording import JOURNAL_ERROR, load
from coplay.web import workers
from coplay.web.bots import Bot, run_bots
from coplay.web.sessions import ServeOptions, SessionHub, Slot
from tests.browser import Server, browser, open_seat, play_with_keys, session_folder, wait_phase

WORKER = re.compile(r"worker (\d+) ready \(pid (\d+)\)")


def test_the_session_is_read_from_the_request_line_s_path():
    assert workers.session_of(b"GET /s/0123456789ab/tilt_y?token=x HTTP/1.1\r\nHost: a\r\n") == "0123456789ab"
    assert workers.session_of(b"GET /maze/ws/0123456789ab/tilt_x HTTP/1.1\r\n") == "0123456789ab"
    assert workers.session_of(b"GET /s/0123456789ab HTTP/1.1\r\n") == "0123456789ab"
    for line in (b"GET / HTTP/1.1\r\n", b"GET /static/play.js HTTP/1.1\r\n", b"GET /s/0123456789abc HTTP/1.1",
                 b"GET /s/0123456789AB HTTP/1.1", b"", b"\r\n", b"GET"):  # fmt: skip
        assert workers.session_of(line) is None, line


@given(st.binary(max_size=200))
def test_any_bytes_give_a_session_id_or_none(head):
    sid = workers.session_of(head)
    assert sid is None or re.fullmatch(r"[0-9a-f]{12}", sid)


def test_a_visit_is_a_request_for_the_root():
    assert workers.is_visit(b"GET / HTTP/1.1\r\n") and workers.is_visit(b"GET /?token=x HTTP/1.1\r\n")
    assert workers.is_visit(b"GET /maze/ HTTP/1.1\r\n", "/maze") and workers.is_visit(b"GET /?t=1 HTTP/1.1", "/maze")
    for line in (b"GET /static/play.js HTTP/1.1", b"GET /s/0123456789ab HTTP/1.1", b"GET //x HTTP/1.1", b""):
        assert not workers.is_visit(line, "/maze"), line


@pytest.mark.parametrize("count", [2, 3, 7])
def test_a_worker_mints_only_ids_of_its_own_slot(tmp_path, count):
    options = ServeOptions(humans=("tilt_y",), config=MazeConfig(), out=tmp_path, partner="zero")
    for index in range(count):
        hub = SessionHub(options, slot=Slot(index, count))
        ids = [hub.mint() for _ in range(200)]
        assert all(re.fullmatch(r"[0-9a-f]{12}", sid) and Slot.of(sid, count) == index for sid in ids)
        assert len(set(ids)) == len(ids)


def test_a_max_sessions_share_is_rounded_up():
    options = ServeOptions(humans=("tilt_y",), config=MazeConfig(), out=None, max_sessions=5)  # type: ignore[arg-type]
    assert workers.share(options, 2).max_sessions == 3 and workers.share(options, 5).max_sessions == 1


def test_the_front_waits_for_a_request_line_leaves_it_in_place_and_closes_a_silent_connection(monkeypatch):
    monkeypatch.setattr(workers, "HEADER_TIMEOUT_S", 0.5)
    front = workers.Front.__new__(workers.Front)

    async def scenario():
        ours, theirs = socket.socketpair()
        ours.setblocking(False)
        reading = asyncio.ensure_future(front._request_line(ours))
        theirs.send(b"GET /ws/0123456789ab")  # half a line: still waiting
        await asyncio.sleep(0.1)
        assert not reading.done()
        theirs.send(b"/tilt_y HTTP/1.1\r\nHost: x\r\n")
        head = await reading
        assert workers.session_of(head) == "0123456789ab"
        assert ours.recv(100).startswith(b"GET /ws/"), "the bytes are left for the worker"
        long, sender = socket.socketpair()
        long.setblocking(False)
        sender.send(b"GET /" + b"a" * workers.REQUEST_LINE_MAX)
        assert await front._request_line(long) is None, "a request line too long is not handed on"
        silent, other = socket.socketpair()
        silent.setblocking(False)
        started = time.monotonic()
        assert await front._request_line(silent) is None
        assert 0.4 < time.monotonic() - started < 2.0
        for s in (ours, theirs, long, sender, silent, other):
            s.close()

    asyncio.run(scenario())


def test_tls_needs_one_worker(tmp_path, capsys):
    from coplay.cli import main

    assert main(["serve", "--tls", "--workers", "2", "--out", str(tmp_path / "o")]) == 2
    assert "--workers hands each connection to a worker by its path, which TLS hides" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def ready_workers(server, count, timeout=60):
    """The pids of the server's workers by index, once ``count`` have said they are ready."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = dict(m.groups() for m in WORKER.finditer("".join(server.stderr)))
        if len(found) >= count:
            return {int(k): int(pid) for k, pid in found.items()}
        time.sleep(0.05)
    raise AssertionError("".join(server.stderr))


@pytest.mark.timeout(300)
def test_a_killed_worker_s_sessions_go_on_in_another_and_the_cut_trial_is_kept_and_played_again(tmp_path):
    trials, count = 3, 6
    args = ["--workers", "2", "--partner", "scripted:expert", "--trials", str(trials), "--max-frames", "40",
            "--max-sessions", str(count)]  # fmt: skip
    with Server(tmp_path, *args) as server:
        pids = ready_workers(server, 2)
        with urllib.request.urlopen(server.url.replace("?", "static/play.js?") if "?" in server.url
                                    else server.url + "static/play.js") as answer:  # fmt: skip
            assert answer.headers["connection"] == "close"  # every request goes through the front
        bots = [Bot(server.url, "P3", seed=k, reconnect=True) for k in range(count)]

        def frames_journalled(sid):
            return sum(p.read_bytes().count(b"\n") - 1 for p in (tmp_path / sid / "recording").glob("*.journal"))

        async def kill_mid_trial():
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:  # a session of worker 1 ten frames into a trial
                ours = [b.report.session for b in bots if b.report.session and Slot.of(b.report.session, 2) == 1]
                playing = [sid for sid in ours if frames_journalled(sid) >= 10]
                if playing:
                    os.kill(pids[1], signal.SIGKILL)
                    return playing[0]
                await asyncio.sleep(0.05)
            raise AssertionError("no session of worker 1 played ten frames")

        async def scenario():
            killer = asyncio.ensure_future(kill_mid_trial())
            reports = await run_bots(bots)
            return reports, await killer

        reports, victim = asyncio.run(scenario())
        said = "".join(server.stderr)
    assert "worker 1 ended (signal 9)" in said and len(WORKER.findall(said)) == 3, said  # and a new worker 1
    # Visits 50 ms apart, each worker holding half of --max-sessions: each got its half, and nobody a 503.
    assert Counter(Slot.of(r.session, 2) for r in reports) == {0: count // 2, 1: count // 2}
    cut_sessions = 0
    for report in reports:
        assert report.closed == "done" and len(report.trials) == trials, report
        played = load(tmp_path / report.session / "recording").trials
        complete = [t.entry["run_trial"] for t in played if t.complete]
        cut = [t for t in played if not t.complete]
        assert complete == list(range(trials)), (report.session, complete)  # every trial once
        for trial in cut:  # a session killed in a trial's first frame has a cut trial of no frames
            assert trial.entry["error"] == JOURNAL_ERROR
            assert played[trial.index + 1].entry["run_trial"] == trial.entry["run_trial"]  # played again next
        if report.session == victim:  # killed ten frames into a trial: they are kept
            assert [t.entry["frames"] >= 10 for t in cut] == [True], [t.entry for t in cut]
        cut_sessions += bool(cut)
        if Slot.of(report.session, 2) == 0:
            assert not cut and report.reconnects == 0  # the other worker's sessions never noticed
    assert cut_sessions >= 1


@pytest.fixture
def chromium():
    with browser() as chromium:
        yield chromium


@pytest.mark.timeout(300)
def test_a_browser_plays_through_the_front(chromium, tmp_path):
    with Server(tmp_path, "--workers", "2", "--partner", "zero", "--trials", "1", "--max-frames", "10") as server:
        page = open_seat(chromium, server.url)
        assert play_with_keys(page) == "done" or wait_phase(page, "done") == "done"
        assert not page.errors and not page.refused
        (trial,) = load(session_folder(page.url, tmp_path) / "recording").trials
        assert trial.complete and trial.entry["frames"] == 10


def alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"


@pytest.mark.timeout(120)
def test_workers_pinned_one_to_a_core_and_gone_when_their_front_is_killed(tmp_path):
    server = Server(tmp_path, "--workers", "2", "--partner", "zero")
    try:
        pids = ready_workers(server, 2)
        cores = sorted(os.sched_getaffinity(0))
        if len(cores) >= 2:
            assert [sorted(os.sched_getaffinity(pids[k])) for k in (0, 1)] == [[cores[0]], [cores[1]]]
        server.stop(signal.SIGKILL)
        deadline = time.monotonic() + 30
        while any(alive(pid) for pid in pids.values()) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(alive(pid) for pid in pids.values()), "a worker outlived its front"
    finally:
        server.stop(signal.SIGKILL)
