"""coplay serve on the open internet: what a visit makes, the Host and Origin checks, the token, the headers, TLS
and the server's own limits. In-process (Starlette's test client) where the app decides, under a real uvicorn on
loopback where the server does (the WebSocket handshake, the header timeout, the concurrency limit)."""

import contextlib
import json
import logging
import os
import socket
import threading
import time

import pytest
from starlette.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from coplay.core.config import MazeConfig
from coplay.core.errors import ConfigError
from coplay.web.gate import LOOPBACK_NAMES, SECURITY_HEADERS, AllowedHosts
from coplay.web.messages import CloseCode
from coplay.web.server import Limits, bind, make_app, server_config
from coplay.web.sessions import ServeOptions, SessionHub

pytestmark = pytest.mark.timeout(120)
HOSTS = AllowedHosts(frozenset({*LOOPBACK_NAMES, "testserver"}))  # testserver: the name the test client asks for


def make_hub(tmp_path, **options):
    defaults = {"humans": ("tilt_y",), "config": MazeConfig(max_frames=5), "out": tmp_path / "out", "partner": "zero"}
    return SessionHub(ServeOptions(**{**defaults, **options}))


@pytest.fixture
def hub(tmp_path):
    hub = make_hub(tmp_path, max_sessions=2)
    yield hub
    hub.close()


def minted(client, query=""):
    response = client.get("/" + query, follow_redirects=False)
    assert response.status_code == 303, response.text
    return response.headers["location"].split("/")[2].split("?")[0]


def folders(hub):
    return sorted(p.name for p in hub.options.out.iterdir() if p.is_dir())


def test_visits_make_nothing_and_only_sessions_with_a_page_count_against_the_cap(hub):
    with TestClient(make_app(hub, hosts=HOSTS)) as client:
        ids = [minted(client) for _ in range(20)]  # more than the cap of 2, as a crawler or link previews would
        assert client.head("/", follow_redirects=False).status_code == 303
        assert len(set(ids)) == 20 and hub.sessions == {} and folders(hub) == []
        assert client.get(f"/s/{ids[0]}/tilt_y").status_code == 200  # a minted id's page is there
        with (
            client.websocket_connect(f"/ws/{ids[0]}/tilt_y") as first,
            client.websocket_connect(f"/ws/{ids[1]}/tilt_y") as second,
        ):
            assert first.receive_json()["type"] == "welcome" and second.receive_json()["type"] == "welcome"
            assert set(hub.sessions) == {ids[0], ids[1]}
            full = client.get("/", follow_redirects=False)
            assert full.status_code == 503 and full.text == CloseCode.FULL.reason
            with pytest.raises(WebSocketDisconnect) as closed, client.websocket_connect(f"/ws/{ids[2]}/tilt_y") as ws:
                ws.receive_json()
            assert closed.value.code == CloseCode.FULL
        # Both pages gone: their sessions wait for them, and count no longer.
        third = minted(client)
        with client.websocket_connect(f"/ws/{third}/tilt_y") as ws:
            assert ws.receive_json()["type"] == "welcome"
        assert set(hub.sessions) == {ids[0], ids[1], third}


def test_idle_is_counted_from_when_the_last_page_left(tmp_path):
    hub = make_hub(tmp_path, max_sessions=2)
    hub.idle_s = 1.0
    try:
        with TestClient(make_app(hub, hosts=HOSTS)) as client:
            sid = minted(client)
            with client.websocket_connect(f"/ws/{sid}/tilt_y") as ws:
                ws.receive_json()
                time.sleep(1.5)  # connected for longer than idle_s
            assert hub.put_away_idle() == []  # it left just now: not idle
            with client.websocket_connect(f"/ws/{sid}/tilt_y") as ws:  # a reload
                assert ws.receive_json()["session"] == sid
            time.sleep(1.3)
            assert hub.put_away_idle() == [sid]
            assert (hub.options.out / sid).is_dir()  # its folder stays, for --resume
            with pytest.raises(WebSocketDisconnect) as closed, client.websocket_connect(f"/ws/{sid}/tilt_y") as ws:
                ws.receive_json()
            assert closed.value.code == CloseCode.UNKNOWN
    finally:
        hub.close()


def test_a_foreign_host_is_refused_and_gets_nothing(hub):
    with TestClient(make_app(hub, hosts=HOSTS)) as client:
        sid = minted(client)
        for host in ("evil.example", "evil.example:8000", "127.0.0.1.evil.example", "", "a b"):
            response = client.get("/", headers={"host": host}, follow_redirects=False)
            assert response.status_code == 400 and "location" not in response.headers, host
            assert client.get(f"/s/{sid}/tilt_y", headers={"host": host}).status_code == 400
            with (
                pytest.raises(WebSocketDisconnect) as closed,
                client.websocket_connect(f"/ws/{sid}/tilt_y", headers={"host": host}) as ws,
            ):
                ws.receive_json()
            assert closed.value.code == CloseCode.HOST, host
        assert hub.sessions == {}


def test_the_port_of_a_loopback_name_is_the_servers():
    hosts = AllowedHosts.for_server("127.0.0.1", 8000)
    assert hosts.allows("127.0.0.1:8000") and hosts.allows("localhost:8000") and hosts.allows("[::1]:8000")
    assert not hosts.allows("localhost:8001") and not hosts.allows("evil.example:8000") and not hosts.allows(None)
    behind = AllowedHosts.for_server("127.0.0.1", 8000, public_url="https://lab.example.org/maze/")
    assert behind.allows("lab.example.org") and behind.allows("LAB.example.org:443")
    assert not behind.allows("example.org")
    assert AllowedHosts.for_server("127.0.0.1", 8000, extra=["*"]).allows("anything.example")


@pytest.mark.parametrize("token", [None, "s3cret"])
def test_a_websocket_from_a_foreign_origin_is_refused_with_or_without_the_token(hub, token):
    query = f"?token={token}" if token else ""
    with TestClient(make_app(hub, hosts=HOSTS, token=token)) as client:
        sid = minted(client, query)
        for origin in ("http://evil.example", "http://testserver.evil.example", "null", "http://testserver:81"):
            with (
                pytest.raises(WebSocketDisconnect) as closed,
                client.websocket_connect(f"/ws/{sid}/tilt_y{query}", headers={"origin": origin}) as ws,
            ):
                ws.receive_json()
            assert closed.value.code == CloseCode.ORIGIN, origin
        assert hub.sessions == {}  # no trial was started, nothing recorded
        with client.websocket_connect(f"/ws/{sid}/tilt_y{query}", headers={"origin": "http://testserver"}) as ws:
            assert ws.receive_json()["type"] == "welcome"  # the page's own origin


def test_every_answer_carries_the_security_headers_and_the_page_its_scripts_nonce(hub):
    with TestClient(make_app(hub, hosts=HOSTS)) as client:
        sid = minted(client)
        answers = {
            "redirect": client.get("/", follow_redirects=False),
            "page": client.get(f"/s/{sid}/tilt_y"),
            "static": client.get("/static/play.js"),
            "generated": client.get("/static/codes.js"),
            "missing": client.get("/s/abcdef012345/tilt_y"),
            "refused": client.get("/", headers={"host": "evil.example"}),
        }
        for name, answer in answers.items():
            for header, value in SECURITY_HEADERS.items():
                assert answer.headers.get(header) == value, (name, header)
            policy = answer.headers["content-security-policy"]
            assert "default-src 'self'" in policy and "frame-ancestors 'none'" in policy, name
        page = answers["page"]
        (nonce,) = [part.split("'nonce-")[1].rstrip("'") for part in page.headers["content-security-policy"]
                    .split(";") if "'nonce-" in part]  # fmt: skip
        assert f'<script type="importmap" nonce="{nonce}">' in page.text
        assert page.text.count("<script") == 2  # the import map, and the entry module (a file, 'self')
        again = client.get(f"/s/{sid}/tilt_y").headers["content-security-policy"]
        assert nonce not in again  # a nonce per answer


def test_the_pair_page_has_no_inline_style_or_script(tmp_path):
    hub = make_hub(tmp_path, humans=("tilt_x", "tilt_y"), partner=None)
    try:
        with TestClient(make_app(hub, hosts=HOSTS)) as client:
            where = client.get("/", follow_redirects=False).headers["location"]
            page = client.get(where)
            assert page.status_code == 200 and page.text.count("<svg") == 2
            assert "<style" not in page.text and "style=" not in page.text and "<script" not in page.text
            assert client.get("/static/pair.css").status_code == 200
    finally:
        hub.close()


def test_the_token_is_one_value(hub):
    with TestClient(make_app(hub, hosts=HOSTS, token="s3cret")) as client:
        for query in ("?token=s3cret&token=x", "?token=x&token=s3cret", "?token=s3cret&token=s3cret", "?token="):
            assert client.get("/" + query, follow_redirects=False).status_code == 403, query
        assert minted(client, "?token=s3cret")


# -- a real uvicorn on loopback ---------------------------------------------------------------------------------------


@contextlib.contextmanager
def live_server(hub, limits=None, **app):
    import uvicorn

    sock = bind("127.0.0.1", 0)
    server = uvicorn.Server(server_config(make_app(hub, **app), limits=limits or Limits()))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started and time.monotonic() < deadline:
        time.sleep(0.02)
    assert server.started
    try:
        yield sock.getsockname()[1]
    finally:
        server.should_exit = True
        thread.join(30)
        sock.close()


def test_a_websocket_without_the_token_is_accepted_and_closed_with_its_code(hub):
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    with live_server(hub, token="s3cret") as port:
        with connect(f"ws://127.0.0.1:{port}/ws/abcdef012345/tilt_y?token=wrong") as ws:  # a 403 would raise here
            with pytest.raises(ConnectionClosed) as closed:
                ws.recv(10)
        assert closed.value.rcvd.code == CloseCode.TOKEN and closed.value.rcvd.reason == CloseCode.TOKEN.reason


def test_bad_utf8_closes_the_channel_quietly_and_refused_messages_are_logged_sparingly(hub, caplog):
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    caplog.set_level(logging.INFO)
    with live_server(hub, hosts=AllowedHosts(frozenset(LOOPBACK_NAMES))) as port:
        sid = minted_live(port)
        with connect(f"ws://127.0.0.1:{port}/ws/{sid}/tilt_y") as ws:
            assert json.loads(ws.recv(10))["type"] == "welcome"  # the session is made
            for _ in range(40):  # under MAX_REFUSED: refused, not closed
                ws.send("{")
            ws.send(json.dumps({"type": "ready"}))
            deadline = time.monotonic() + 10
            while hub.get(sid).phases["tilt_y"]["phase"] == "waiting" and time.monotonic() < deadline:
                time.sleep(0.02)
        lines = [r for r in caplog.records if "refused a message" in r.getMessage()]
        assert 1 <= len(lines) <= 6, [r.getMessage() for r in lines]
        with connect(f"ws://127.0.0.1:{port}/ws/{sid}/tilt_y") as ws:
            with ws.send_context():  # a text frame that is not UTF-8, which the client would never send itself
                ws.protocol.send_text(b"\xff\xfe not utf-8")
            with pytest.raises(ConnectionClosed) as closed:
                while True:
                    ws.recv(10)
        assert closed.value.rcvd is None or closed.value.rcvd.code == 1007
    assert not [r for r in caplog.records if r.exc_info], [r.getMessage() for r in caplog.records if r.exc_info]


def minted_live(port):
    import http.client

    connection = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    connection.request("GET", "/")
    location = connection.getresponse().getheader("location")
    connection.close()
    return location.split("/")[2]


def test_connections_that_never_finish_their_headers_are_closed_and_concurrency_is_capped(hub):
    limits = Limits(header_timeout_s=0.5, concurrency=8)
    with live_server(hub, limits=limits) as port:
        slow = []
        for _ in range(6):
            sock = socket.create_connection(("127.0.0.1", port), timeout=10)
            sock.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: ")  # and never the rest
            slow.append(sock)
        for sock in slow:
            assert sock.recv(100) == b""  # closed by the server, well within recv's 10 s
            sock.close()
        held = [socket.create_connection(("127.0.0.1", port), timeout=10) for _ in range(8)]
        try:
            sock = socket.create_connection(("127.0.0.1", port), timeout=10)
            sock.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
            assert sock.recv(100).startswith(b"HTTP/1.1 503")  # beyond the cap: refused, not queued for good
            sock.close()
        finally:
            for sock in held:
                sock.close()
        assert minted_live(port)  # the server goes on


def test_a_key_is_private_whether_new_or_rewritten_and_a_kept_certificate_matches_its_key(tmp_path):
    from coplay.web.tls import check_pair, self_signed

    cert, key = self_signed(tmp_path, ["127.0.0.1"])
    first = cert.read_bytes()
    key.chmod(0o644)
    other, other_key = self_signed(tmp_path / "other", ["127.0.0.1"])
    key.write_bytes(other_key.read_bytes())  # the key of another pair, beside this certificate
    assert self_signed(tmp_path, ["127.0.0.1"])[0].read_bytes() != first  # not kept: remade, as a pair
    assert key.stat().st_mode & 0o777 == 0o600  # rewritten over a 0644 file
    check_pair(cert, key)
    with pytest.raises(ConfigError, match="not the certificate's"):
        check_pair(cert, other_key)
    os.chmod(other_key, 0o600)
