"""The browser seat end to end: `coplay serve` on loopback and a real headless Chromium playing whole trials.

Trials are cut to 25 frames (5 s) with --max-frames to keep the tests short, to 15 or 10 where a test needs no
more (it checks neither a trial cut at a given time nor many frames drawn); the game is otherwise the paper's.
"""

import math
import re
import signal
import time

import numpy as np
import pytest

from coplay.play.recording import load
from tests.browser import Server, browser, open_seat, play_with_keys, session_folder, wait_phase

pytestmark = [pytest.mark.timeout(240), pytest.mark.slow]
SHORT = ["--max-frames", "25"]
SHORTER = ["--max-frames", "15"]  # 3 s: more than the tilt stream's 2 s period
SHORTEST = ["--max-frames", "10"]  # 2 s: a trial to learn after, of any length


@pytest.fixture(scope="module")
def shared_chromium():
    """One Chromium for the module's tests: launching one costs about a second of CPU."""
    with browser() as chromium:
        yield chromium


@pytest.fixture
def chromium(shared_chromium):
    """The module's browser, every page a test opened closed after it: pages left from earlier tests would go on
    drawing at 60 frames a second (each ``new_page`` has a context of its own, so closing the contexts does it)."""
    assert shared_chromium.contexts == [], "a page left open by an earlier test"
    yield shared_chromium
    for context in list(shared_chromium.contexts):
        context.close()


def intents(trial, seat):
    return trial.table.column(f"intent_{seat}").to_numpy()


def test_a_whole_trial_with_the_arrow_keys_next_to_the_scripted_expert(chromium, tmp_path):
    with Server(tmp_path, "--partner", "scripted:expert", "--trials", "1", "--participant", "K1", *SHORT) as server:
        page = open_seat(chromium, server.url)
        assert page.evaluate("window.coplay.stats.states") >= 1  # the start drawn before the trial
        assert play_with_keys(page) in ("done", "waiting")
        wait_phase(page, "done")
        drawn = page.evaluate("window.coplay.stats")
        folder = session_folder(page.url, tmp_path)
        assert page.errors == [] and page.refused == []  # no error, and the page lives within its CSP
    assert drawn["framesDrawn"] > 50 and drawn["states"] >= 50
    recording = load(folder / "recording")
    assert recording.manifest["participant"] == "K1"
    assert recording.seats["tilt_y"]["kind"] == "browser-human"
    assert recording.seats["tilt_x"]["name"] == "expert"
    (trial,) = recording.trials
    assert trial.complete and 1 <= trial.entry["frames"] <= 25
    shown = intents(trial, "tilt_y")
    assert np.all(np.isfinite(shown))  # an intent on every frame
    assert shown.max() > 0.2 and shown.min() < -0.2  # the keys tilted the handheld angle both ways
    inputs = trial.frame_inputs("tilt_y")
    assert [row["frame"] for row in inputs] == list(range(trial.entry["frames"]))
    assert {row["device"] for row in inputs} == {"keyboard"}
    assert all(row["event_time"] <= row["arrival"] + 0.05 and row["arrival"] <= row["applied"] for row in inputs)
    assert [row["frame"] for row in trial.frame_timing()] == list(range(trial.entry["frames"]))
    assert sum(not row["held"] for row in inputs) >= 0.8 * trial.entry["frames"]  # a new intent nearly every frame
    # The recording is any other recording: a replay plays the person's intents again, a proxy clones them, the
    # curves read it.
    from coplay.cli import main
    from coplay.core.config import MazeConfig
    from coplay.env import MazeEnv
    from coplay.play import run_trials
    from partners import make_partner

    config = MazeConfig(max_frames=25)
    replay = make_partner(f"replay:{folder / 'recording'}", config, seat="tilt_y")
    expert = make_partner("scripted:expert", config, seat="tilt_x")
    (again,) = run_trials(MazeEnv(config), {"tilt_x": expert, "tilt_y": replay}, 1)
    assert again.frames >= 1
    assert main(["fit-proxy", str(folder / "recording"), "--seat", "tilt_y", "-o", str(tmp_path / "k1.proxy"),
                 "--epochs", "2"]) == 0  # fmt: skip
    assert make_partner(f"proxy:{tmp_path / 'k1.proxy'}", config, seat="tilt_y").name
    assert main(["curves", f"K1={folder / 'recording'}", "--out", str(tmp_path / "curves"), "--block", "1"]) == 0


def test_a_phone_tilt_stream_steers_the_seat(chromium, tmp_path):
    with Server(tmp_path, "--partner", "scripted:expert", "--trials", "1", *SHORTER) as server:
        page = open_seat(chromium, server.url)
        # A phone's tilt, as a stream of synthetic DeviceOrientation events at 60 Hz: gamma (tilt_y's axis) swings
        # +-20 degrees with a 2 s period.
        page.evaluate("""() => {
            const t0 = performance.now();
            window.tiltTimer = setInterval(() => {
                const gamma = 20 * Math.sin(2 * Math.PI * (performance.now() - t0) / 2000);
                window.dispatchEvent(new DeviceOrientationEvent("deviceorientation", {alpha: 0, beta: 3, gamma}));
            }, 16);
        }""")
        page.wait_for_function("() => window.coplay.live === 'tilt'")  # a function: the CSP lets no string be eval'd
        page.keyboard.press("Space")  # the start, as a tap on Start would be
        wait_phase(page, "done", timeout=60)
        folder = session_folder(page.url, tmp_path)
        assert page.errors == []
    (trial,) = load(folder / "recording").trials
    inputs = trial.frame_inputs("tilt_y")
    assert {row["device"] for row in inputs} == {"tilt"}
    shown = intents(trial, "tilt_y")
    assert np.all(np.isfinite(shown)) and np.all(np.abs(shown) <= math.radians(20) + 1e-6)
    assert shown.max() > math.radians(8) and shown.min() < -math.radians(8)


def test_two_people_in_two_pages_play_one_trial_together(chromium, tmp_path):
    with Server(tmp_path, "--seat", "both", "--trials", "1", *SHORTER) as server:
        lobby = chromium.new_page()
        lobby.goto(server.url)
        links = lobby.eval_on_selector_all("a.seat", "links => links.map(a => a.href)")
        assert [link.rsplit("/", 1)[1] for link in links] == ["tilt_x", "tilt_y"]
        assert lobby.locator("svg").count() == 2  # a QR code per seat
        pages = {seat: open_seat(chromium, link) for seat, link in zip(("tilt_x", "tilt_y"), links, strict=True)}
        pages["tilt_x"].keyboard.press("Space")
        assert wait_phase(pages["tilt_x"], "waiting_partner") == "waiting_partner"
        assert pages["tilt_y"].evaluate("window.coplay.phase") == "waiting"  # a trial starts when both are ready
        pages["tilt_y"].keyboard.press("Space")
        for page in pages.values():
            wait_phase(page, "playing", timeout=30)
        pages["tilt_x"].keyboard.down("ArrowUp")
        pages["tilt_y"].keyboard.down("ArrowRight")
        for page in pages.values():
            wait_phase(page, "done", timeout=60)
        folder = session_folder(lobby.url, tmp_path)
    recording = load(folder / "recording")
    assert {seat: recording.seats[seat]["kind"] for seat in ("tilt_x", "tilt_y")} == {
        "tilt_x": "browser-human",
        "tilt_y": "browser-human",
    }
    (trial,) = recording.trials
    for seat in ("tilt_x", "tilt_y"):
        assert np.all(np.isfinite(intents(trial, seat)))
        assert len(trial.frame_inputs(seat)) == trial.entry["frames"]
    assert intents(trial, "tilt_x").min() < -0.2 and intents(trial, "tilt_y").max() > 0.2  # each page its own axis


def test_a_reload_mid_trial_ends_it_as_disconnected_and_the_session_goes_on(chromium, tmp_path):
    with Server(tmp_path, "--partner", "zero", "--trials", "2", *SHORT) as server:
        page = open_seat(chromium, server.url)
        page.keyboard.press("Space")
        wait_phase(page, "playing", timeout=30)
        page.wait_for_timeout(1500)
        page.reload()
        wait_phase(page, "waiting")
        assert page.evaluate("window.coplay.phase") == "waiting"
        assert play_with_keys(page) == "done" or wait_phase(page, "done") == "done"
        folder = session_folder(page.url, tmp_path)
    first, second = load(folder / "recording").trials
    reasons = first.table.column("truncation_reason").to_pylist()
    assert first.complete and reasons[-1] == "disconnected" and first.entry["frames"] < 25
    assert first.entry["safety_events"][0]["kind"] == "disconnected"
    assert second.complete and second.entry["run_trial"] == 1 and second.entry["frames"] == 25  # zero never wins


def test_a_killed_server_resumed_loses_no_completed_trial(chromium, tmp_path):
    args = ["--partner", "zero", "--trials", "2", *SHORT]
    server = Server(tmp_path, *args)
    try:
        page = open_seat(chromium, server.url)
        assert play_with_keys(page) == "waiting"  # trial 1 done, the session waits for trial 2
        folder = session_folder(page.url, tmp_path)
        page.keyboard.press("Space")
        wait_phase(page, "playing", timeout=30)
        page.wait_for_timeout(1000)
    finally:
        assert server.stop(signal.SIGKILL) == -signal.SIGKILL
    assert [t.entry["run_trial"] for t in load(folder / "recording").trials] == [0]
    with Server(tmp_path, *args, "--resume") as resumed:
        assert f"s/{folder.name}" in "".join(resumed.stderr) or _said(resumed, folder.name)
        base = resumed.url.split("?")[0].rstrip("/")
        page = open_seat(chromium, f"{base}/s/{folder.name}/tilt_y")
        assert play_with_keys(page) == "done" or wait_phase(page, "done") == "done"
    trials = load(folder / "recording").trials
    # The trial the kill cut is kept from its journal, marked cut short, and played again.
    assert [(t.entry["run_trial"], t.complete) for t in trials] == [(0, True), (1, False), (1, True)]
    assert "journal" in trials[1].entry["error"] and trials[1].entry["frames"] > 0
    assert (folder / "trials.csv").read_text().count("\n") == 3  # header and two trials


def test_a_server_stopped_mid_trial_records_it_cut_short_and_plays_it_again_on_resume(chromium, tmp_path):
    args = ["--partner", "zero", "--trials", "1", *SHORT]
    with Server(tmp_path, *args) as server:
        page = open_seat(chromium, server.url)
        folder = session_folder(page.url, tmp_path)
        page.keyboard.press("Space")
        wait_phase(page, "playing", timeout=30)
        page.wait_for_timeout(1000)
        server.stop(signal.SIGTERM)  # as Ctrl-C: uvicorn closes every page, the sessions stop first
    (cut,) = load(folder / "recording").trials
    assert not cut.complete and "Stopped" in cut.entry["error"]  # not a "disconnected" trial that counted
    with Server(tmp_path, *args, "--resume") as resumed:
        base = resumed.url.split("?")[0].rstrip("/")
        page = open_seat(chromium, f"{base}/s/{folder.name}/tilt_y")
        page.keyboard.press("Space")
        wait_phase(page, "done", timeout=60)
    first, again = load(folder / "recording").trials
    assert (first.complete, again.complete) == (False, True) and again.entry["run_trial"] == 0


def _said(server, text, wait=5.0):
    deadline = time.monotonic() + wait
    while time.monotonic() < deadline:
        if text in "".join(server.stderr):
            return True
        time.sleep(0.05)
    return False


PROTOCOL = """name = "browser-test"
start = "checkpoint"
buffer_size = 1000

[[steps]]
kind = "train"
trials = 2
updates_per_trial = 20
"""


def test_an_agent_learns_between_trials_in_the_browser_and_is_checkpointed_after_each(chromium, tmp_path):
    from trainers.checkpoint import load_trainer, save_checkpoint
    from trainers.config import SACConfig
    from trainers.sac import SACTrainer

    agent = SACTrainer(SACConfig.from_dict({"compile": False}), seat="tilt_x")
    save_checkpoint(tmp_path / "agent.pt", agent)
    (tmp_path / "protocol.toml").write_text(PROTOCOL)
    out = tmp_path / "sessions"
    with Server(out, "--protocol", str(tmp_path / "protocol.toml"), "--from", str(tmp_path / "agent.pt"),
                *SHORTEST) as server:  # fmt: skip
        page = open_seat(chromium, server.url)
        folder = session_folder(page.url, out)
        assert play_with_keys(page) == "waiting"
        after_first = load_trainer(folder / "agent-tilt_x.pt")[0].learner.updates  # checkpointed after trial 1
        assert play_with_keys(page) == "done" or wait_phase(page, "done") == "done"
    assert after_first == 20
    assert load_trainer(folder / "agent-tilt_x.pt")[0].learner.updates == 40  # its updates grow, trial by trial
    rows = (folder / "trials.csv").read_text().splitlines()
    assert len(rows) == 3
    assert len(load(folder / "recording").trials) == 2
    from coplay.cli import main

    assert main(["report", str(out), "-o", str(tmp_path / "report.html")]) == 0  # the report reads the session
    assert "browser-test" in (tmp_path / "report.html").read_text()


def test_tls_serves_https_and_the_page_is_a_secure_context_for_the_phone_tilt(chromium, tmp_path):
    with Server(tmp_path, "--tls", "--partner", "zero", "--trials", "1", *SHORT) as server:
        assert server.url.startswith("https://")
        context = chromium.new_context(ignore_https_errors=True)  # coplay's own self-signed certificate
        page = context.new_page()
        page.goto(server.url)
        wait_phase(page, "waiting")
        assert page.evaluate("window.isSecureContext") and page.url.startswith("https://")
        context.close()
    assert (tmp_path / "tls" / "cert.pem").exists() and (tmp_path / "tls" / "key.pem").stat().st_mode & 0o077 == 0


def test_a_page_closed_for_good_shows_its_codes_reason_and_does_not_reconnect(chromium, tmp_path):
    from coplay.web.messages import CloseCode

    with Server(tmp_path, "--partner", "zero", "--trials", "1", *SHORT) as server:
        # The real page at an unknown session's URL (the server serves no page there, so the request goes to a
        # session's): its channel is closed with CloseCode.UNKNOWN and the server's reason.
        known = chromium.new_page().request.get(server.url).url
        unknown = server.url.split("?")[0].rstrip("/") + "/s/000000000000/tilt_y"
        page = chromium.new_page()
        page.errors, sockets = [], []
        page.on("pageerror", lambda error: page.errors.append(str(error)))
        page.on("websocket", lambda ws: sockets.append(ws.url))
        page.route(unknown, lambda route: route.continue_(url=known))
        # A close with no reason: the page says what the server's module gives for the code.
        quiet = chromium.new_page()
        quiet.route_web_socket(re.compile(r"/ws/"), lambda ws: ws.close(code=int(CloseCode.REPLACED)))
        for each, url in ((page, unknown), (quiet, server.url)):
            each.goto(url)
            each.wait_for_function("() => document.getElementById('conn').classList.contains('fatal')", timeout=10_000)
        page.wait_for_timeout(1500)  # three times the first reconnect's backoff
        assert page.inner_text("#message") == CloseCode.UNKNOWN.reason and page.inner_text("#conn") == "disconnected"
        assert quiet.inner_text("#message") == CloseCode.REPLACED.reason
        assert sockets == [unknown.replace("http", "ws", 1).replace("/s/", "/ws/")]  # one try, no reconnect
        assert page.evaluate("window.coplay.phase") is None and page.errors == []
