"""coplay serve's web app in-process (Starlette's TestClient): sessions, the token, static files, bad messages."""

import contextlib
import json
import re
import subprocess
import sys
import time
from importlib import resources

import pytest
from starlette.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from coplay.core.config import MazeConfig
from coplay.web.gate import LOOPBACK_NAMES, AllowedHosts
from coplay.web.messages import CloseCode
from coplay.web.server import GENERATED, MAX_REFUSED, make_app
from coplay.web.sessions import ServeOptions, SessionHub

pytestmark = pytest.mark.timeout(120)
NOW_MS = 1.766e12
CLOSE_POLICY, CLOSE_TOKEN, CLOSE_UNKNOWN = CloseCode.POLICY, CloseCode.TOKEN, CloseCode.UNKNOWN


@pytest.fixture
def hub(tmp_path):
    options = ServeOptions(humans=("tilt_y",), config=MazeConfig(max_frames=5), out=tmp_path / "out", partner="zero")
    hub = SessionHub(options)
    yield hub
    hub.close()


TEST_HOSTS = AllowedHosts(frozenset({*LOOPBACK_NAMES, "testserver"}))  # testserver: the name the test client asks for


def in_process(hub, **app):
    """The app on Starlette's test client."""
    return TestClient(make_app(hub, hosts=TEST_HOSTS, **app))


def new_session(client, query=""):
    response = client.get("/" + query, follow_redirects=False)
    assert response.status_code == 303, response.text
    match = re.fullmatch(r"/s/([0-9a-f]{12})/tilt_y(\?token=\w+)?", response.headers["location"])
    assert match, response.headers["location"]
    return match.group(1), response.headers["location"]


def receive_until(ws, kind, limit=500):
    for _ in range(limit):
        message = ws.receive_json()
        if message["type"] == kind:
            return message
    raise AssertionError(f"no {kind} message in {limit}")


def test_a_visit_makes_a_session_whose_page_and_channel_work(hub):
    with in_process(hub) as client:
        sid, where = new_session(client)
        page = client.get(where)
        assert page.status_code == 200 and "/static/play.js" in page.text and "__QUERY__" not in page.text
        assert client.get("/static/play.js").status_code == 200
        with client.websocket_connect(f"/ws/{sid}/tilt_y") as ws:
            welcome = ws.receive_json()
            assert welcome["type"] == "welcome" and welcome["seat"] == "tilt_y" and welcome["session"] == sid
            assert welcome["maze"]["goal"] == [0.17, -0.14] and welcome["maze"]["max_frames"] == 5
            assert receive_until(ws, "phase")["phase"] == "waiting"
            ws.send_text(json.dumps({"type": "intent", "angle": 0.25, "t": NOW_MS, "device": "gamepad"}))
            deadline = time.monotonic() + 5
            while hub.get(sid).links["tilt_y"].take()[0] is None and time.monotonic() < deadline:
                time.sleep(0.01)
            intent, _ = hub.get(sid).links["tilt_y"].take()
            assert intent.angle == 0.25 and intent.device == "gamepad"
        second, _ = new_session(client)
        assert second != sid and set(hub.sessions) == {sid}  # a visit's id, a session only when a page connects


def test_unknown_sessions_and_seats_are_refused(hub):
    with in_process(hub) as client:
        sid, _ = new_session(client)
        assert client.get("/s/abcdef012345/tilt_y").status_code == 404
        assert client.get(f"/s/{sid}/tilt_x").status_code == 404  # the partner's seat is not a person's
        assert client.get("/s/../../etc/tilt_y").status_code == 404
        for path in ("/ws/abcdef012345/tilt_y", f"/ws/{sid}/tilt_x", f"/ws/{sid}/robot"):
            with pytest.raises(WebSocketDisconnect) as closed, client.websocket_connect(path) as ws:
                ws.receive_json()
            assert closed.value.code == CLOSE_UNKNOWN


@pytest.mark.parametrize(
    "path",
    [
        "/static/../sessions.py",
        "/static/../../../../etc/passwd",
        "/static/%2e%2e/sessions.py",
        "/static/%2e%2e%2fsessions.py",
        "/static/..%2f..%2fcli%2fserve.py",
        "/static//etc/passwd",
        "/static/%2fetc%2fpasswd",
        "/static/play.js%00.txt",
    ],
)
def test_static_files_come_from_the_package_only(hub, path):
    with in_process(hub) as client:
        response = client.get(path)
        assert response.status_code in (400, 404), (path, response.status_code)
        assert "import" not in response.text and "root:" not in response.text


def test_with_a_token_every_url_and_channel_needs_it(hub):
    with in_process(hub, token="s3cret") as client:
        assert client.get("/", follow_redirects=False).status_code == 403
        assert client.get("/?token=wrong", follow_redirects=False).status_code == 403
        assert client.get("/static/play.js").status_code == 403
        assert not hub.sessions  # a refused request makes nothing
        sid, where = new_session(client, "?token=s3cret")
        assert where.endswith("?token=s3cret")
        page = client.get(where)
        assert page.status_code == 200 and "/static/play.js?token=s3cret" in page.text
        assert client.get(f"/s/{sid}/tilt_y").status_code == 403
        with pytest.raises(WebSocketDisconnect) as closed, client.websocket_connect(f"/ws/{sid}/tilt_y") as ws:
            ws.receive_json()
        assert closed.value.code == CLOSE_TOKEN
        with client.websocket_connect(f"/ws/{sid}/tilt_y?token=s3cret") as ws:
            assert ws.receive_json()["type"] == "welcome"


STATIC = resources.files("coplay.web") / "static"
IMPORT = re.compile(  # import ... from "x", export ... from "x", import "x", import("x")
    r"""^\s*(?:import|export)\b[^;'"]*?\bfrom\s*["']([^"']+)["']"""
    r"""|^\s*import\s*["']([^"']+)["']|\bimport\(\s*["']([^"']+)["']""",
    re.M,
)


def imported_modules(entry="play.js", generated=False):
    """The page's modules that ``entry`` imports, directly or not, by name (each a relative import of static/): its
    files, or with ``generated`` the modules the server builds (``GENERATED``) that they import."""
    found, built, todo = set(), set(), [entry]
    while todo:
        for match in IMPORT.finditer((STATIC / todo.pop()).read_text()):
            specifier = next(group for group in match.groups() if group)
            assert specifier.startswith("./") and "/" not in specifier[2:], specifier  # a file of static/ itself
            name = specifier[2:]
            if name in GENERATED:
                built.add(name)
            elif name not in found:
                found.add(name)
                todo.append(name)
    return built if generated else found


def test_the_import_map_carries_the_token_to_every_module_the_page_imports(hub):
    modules = imported_modules()
    assert {"net.js", "input.js", "scene.js", "page.js"} <= modules
    with in_process(hub, token="s3cret") as client:
        _, where = new_session(client, "?token=s3cret")
        page = client.get(where).text
        maps = re.findall(r'<script type="importmap" nonce="[\w-]+">(.*?)</script>', page, re.S)
        assert len(maps) == 1 and page.index('type="importmap"') < page.index('<script type="module"')
        imports = json.loads(maps[0])["imports"]
        for name in modules:
            assert imports.get(f"/static/{name}") == f"/static/{name}?token=s3cret", name
            response = client.get(imports[f"/static/{name}"])
            assert response.status_code == 200 and response.text == (STATIC / name).read_text(), name
            assert client.get(f"/static/{name}").status_code == 403  # what the import without the map would get
        assert "__QUERY__" not in page


def close_codes(module_text):
    """What the served close-code module's ``FINAL_CLOSES`` holds: {code: reason}."""
    (literal,) = re.findall(r"^export const FINAL_CLOSES = new Map\((.*)\);$", module_text, re.M)
    return {code: reason for code, reason in json.loads(literal)}


def test_the_close_codes_module_is_built_from_the_enum_and_imported_through_the_map_with_the_token(hub):
    assert imported_modules(generated=True) == {"codes.js"} == set(GENERATED)  # net.js imports it
    assert not (STATIC / "codes.js").is_file()  # no copy of it lies among the files
    with in_process(hub, token="s3cret") as client:
        _, where = new_session(client, "?token=s3cret")
        (imports,) = re.findall(r'<script type="importmap" nonce="[\w-]+">(.*?)</script>', client.get(where).text, re.S)
        url = json.loads(imports)["imports"]["/static/codes.js"]
        assert url == "/static/codes.js?token=s3cret"
        assert client.get("/static/codes.js").status_code == 403
        response = client.get(url)
    assert response.status_code == 200 and response.headers["content-type"].startswith("text/javascript")
    assert close_codes(response.text) == {int(code): code.reason for code in CloseCode}
    assert list(close_codes(response.text)) == [
        4004,
        4400,
        4401,
        4403,
        4409,
        1008,
        1009,
        4503,
        4300,
    ]  # pages know these
    assert re.findall(r"^(?:export\s+)?(?:let|var)\b.*", response.text, re.M) == []


def test_no_page_file_holds_a_close_code_of_its_own():
    # A close code the page names comes from the server's module: the enum's, and any other a page might name
    # (1001 to 1015 are the protocol's own, 4001 to 4999 are an application's).
    codes = {int(code) for code in CloseCode} | set(range(1001, 1016)) | set(range(4001, 5000))
    for item in STATIC.iterdir():
        if item.suffix in (".js", ".html"):
            literals = {int(n) for n in re.findall(r"(?<![\w.])\d{4}(?![\w.])", item.read_text())}
            assert literals & codes == set(), item.name


def test_the_page_modules_declare_no_top_level_let_or_var():
    scripts = [item for item in STATIC.iterdir() if item.name.endswith(".js")]
    assert {item.name for item in scripts} >= {"play.js", *imported_modules()}
    for script in scripts:
        text = script.read_text()
        # Top-level statements start at column 0; a function's or a factory's own lets are indented.
        assert re.findall(r"^(?:export\s+)?(?:let|var)\b.*", text, re.M) == [], script.name


BAD = [
    "not json",
    '{"type": "intent", "angle": NaN, "t": 1766000000000, "device": "keyboard"}',
    '{"type": "intent", "angle": Infinity, "t": 1766000000000, "device": "keyboard"}',
    '{"type": "intent", "angle": 1e999, "t": 1766000000000, "device": "keyboard"}',
    json.dumps({"type": "intent", "angle": 3.0, "t": NOW_MS, "device": "keyboard"}),
    json.dumps({"type": "intent", "angle": 0.1, "t": NOW_MS, "device": "keyboard", "file": "/etc/passwd"}),
    json.dumps({"type": "partner", "spec": "learned:/tmp/agent.pt"}),
    json.dumps({"type": "ready", "pad": "x" * 2000}),
]


def test_bad_messages_get_an_error_frame_and_change_nothing_and_a_flood_is_closed(hub):
    with in_process(hub) as client:
        sid, _ = new_session(client)
        with client.websocket_connect(f"/ws/{sid}/tilt_y") as ws:
            link = hub.get(sid).links["tilt_y"]
            codes = []
            for text in BAD:
                ws.send_text(text)
                codes.append(receive_until(ws, "error")["error"])
                time.sleep(0.21)  # error frames are spaced, so that a flood cannot be amplified
            assert codes == ["bad_json", "bad_number", "bad_number", "bad_value", "out_of_range", "bad_message",
                             "unknown_type", "too_big"]  # fmt: skip
            ws.send_bytes(b'{"type": "ready"}')
            assert receive_until(ws, "error")["error"] == "bad_message"
            assert link.take() == (None, False) and not link.ready.is_set()  # nothing reached the game
            with pytest.raises(WebSocketDisconnect) as closed:
                for _ in range(MAX_REFUSED + 5):
                    ws.send_text("{")
                receive_until(ws, "never", limit=10_000)
            assert closed.value.code == CLOSE_POLICY
        assert not link.connected and link.take() == (None, False)


def test_too_frequent_messages_are_dropped(hub):
    with in_process(hub) as client:
        sid, _ = new_session(client)
        with client.websocket_connect(f"/ws/{sid}/tilt_y") as ws:
            link = hub.get(sid).links["tilt_y"]
            for k in range(1000):  # at once: beyond the burst of 200 and several seconds of the rate
                ws.send_text(json.dumps({"type": "intent", "angle": k / 1000, "t": NOW_MS, "device": "mouse"}))
            ws.send_text('{"type": "ready"}')  # never dropped: only intents are limited
            assert receive_until(ws, "error", limit=5000)["error"] == "too_frequent"
            deadline = time.monotonic() + 60
            while hub.get(sid).phases["tilt_y"]["phase"] == "waiting" and time.monotonic() < deadline:
                time.sleep(0.01)
            assert hub.get(sid).phases["tilt_y"]["phase"] in ("countdown", "playing")  # the ready got through
            assert receive_until(ws, "ping", limit=5000)  # still open: dropped intents do not close a page
        intent, _ = link.take()
        assert intent is not None and intent.seq < 1000  # some were dropped


def test_a_second_page_on_a_seat_takes_it_over_and_the_first_is_told(hub):
    with in_process(hub) as client:
        sid, _ = new_session(client)
        with client.websocket_connect(f"/ws/{sid}/tilt_y") as first:
            first.receive_json()
            with client.websocket_connect(f"/ws/{sid}/tilt_y") as second:
                assert second.receive_json()["type"] == "welcome"
                with contextlib.suppress(Exception):  # the replaced page's word no longer counts
                    first.send_text(json.dumps({"type": "intent", "angle": 0.5, "t": NOW_MS, "device": "tilt"}))
                with pytest.raises(WebSocketDisconnect) as closed:
                    receive_until(first, "never", limit=10_000)
                assert closed.value.code == 4409
                link = hub.get(sid).links["tilt_y"]
                assert link.connected and link.take() == (None, False)


def test_a_non_loopback_bind_prints_a_token_and_refuses_requests_without_it(tmp_path):
    import urllib.error
    import urllib.request

    server = subprocess.Popen(
        [sys.executable, "-m", "coplay.cli", "serve", "--host", "0.0.0.0", "--port", "0", "--out", str(tmp_path),
         "--partner", "zero"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        line = server.stdout.readline()
        match = re.search(r"open https?://[^:/]+:(\d+)/\?token=([\w-]+)", line)
        assert match, line
        port, token = match.groups()
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10)
        assert refused.value.code == 403
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/?token={token}", timeout=10) as page:
            assert page.status == 200 and f"token={token}" in page.url
    finally:
        server.terminate()
        server.wait(20)
    # uvicorn shuts down gracefully, then lets the SIGTERM it caught end the process as SIGTERM does.
    assert server.returncode in (0, -15), server.stderr.read()


def test_the_self_signed_certificate_is_kept_while_it_covers_the_host(tmp_path):
    from cryptography import x509

    from coplay.web.tls import self_signed

    cert, key = self_signed(tmp_path, ["127.0.0.1"])
    first = cert.read_bytes()
    names = x509.load_pem_x509_certificate(first).extensions.get_extension_for_class(x509.SubjectAlternativeName)
    assert "localhost" in {str(n) for n in names.value.get_values_for_type(x509.DNSName)}
    assert key.stat().st_mode & 0o777 == 0o600
    assert self_signed(tmp_path, ["127.0.0.1"])[0].read_bytes() == first  # a restart keeps it
    assert self_signed(tmp_path, ["coplay.example"])[0].read_bytes() != first  # another host: a new one
    cert.write_text("not a certificate")
    assert b"BEGIN CERTIFICATE" in self_signed(tmp_path, ["127.0.0.1"])[0].read_bytes()


def test_a_page_that_goes_during_the_countdown_is_waited_for_and_no_trial_is_played_without_it(hub):
    with in_process(hub) as client:
        sid, _ = new_session(client)
        with client.websocket_connect(f"/ws/{sid}/tilt_y") as ws:
            ws.send_text('{"type": "ready"}')
            while receive_until(ws, "phase")["phase"] != "countdown":
                pass
        with client.websocket_connect(f"/ws/{sid}/tilt_y") as ws:
            # The countdown runs out and the session goes back to waiting for this page, instead of playing.
            phase = "countdown"
            while phase == "countdown":
                phase = receive_until(ws, "phase")["phase"]
            assert phase == "waiting"
        assert not list((hub.options.out / sid).glob("recording/trial_*.parquet"))


def test_a_resumed_session_records_where_it_recorded_before(tmp_path):
    from coplay.web.sessions import WebSession

    options = ServeOptions(humans=("tilt_y",), config=MazeConfig(max_frames=5), out=tmp_path / "out", partner="zero",
                           record=tmp_path / "recordings")  # fmt: skip
    plan = options.plan("0123456789ab")
    assert plan.extra["record"] == str((tmp_path / "recordings" / "0123456789ab").resolve())
    plain = ServeOptions(humans=("tilt_y",), config=MazeConfig(max_frames=5), out=tmp_path / "out", partner="zero")
    again = WebSession("0123456789ab", plan, plain, resume=True)
    assert again.live.record == tmp_path / "recordings" / "0123456789ab"


def test_every_frame_a_page_gets_in_a_whole_trial_is_a_declared_server_message(hub):
    import dataclasses
    import typing

    from coplay.web import messages

    declared = {}
    for kind in typing.get_args(messages.ServerMessage):
        declared[kind.type] = {"type"} | {f.name for f in dataclasses.fields(kind)}
    seen = set()
    with in_process(hub) as client:
        sid, _ = new_session(client)
        with client.websocket_connect(f"/ws/{sid}/tilt_y") as ws:
            welcome = ws.receive_json()
            assert welcome["input"]["max_intent"] == messages.PAGE_MAX_INTENT, "the page's numbers come from here"
            assert welcome["countdown"]["beeps"] == 3 and welcome["countdown"]["gap"] > 0
            frames = [welcome]
            ws.send_text('{"type": "ready"}')
            ws.send_text('{"type": "nonsense"}')  # an error frame
            while not (frames[-1]["type"] == "status"):  # the trial's end (5 frames)
                frames.append(ws.receive_json())
            for frame in frames:
                assert frame["type"] in declared, frame
                assert set(frame) == declared[frame["type"]], frame
                seen.add(frame["type"])
    assert {"welcome", "phase", "cue", "state", "status", "error"} <= seen, seen
