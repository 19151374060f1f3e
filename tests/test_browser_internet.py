"""coplay serve as the open internet meets it, in a real headless Chromium: a foreign site (a name rebound to this
machine, a page that frames ours or opens our WebSocket) reaches nothing, and a whole trial is played through
Debian's nginx in front of ``coplay serve --root-path``, WebSocket and all.

nginx is Debian's package (``.ci/run`` installs it, as it does chromium); without it the proxy test fails, naming
what to install.
"""

import contextlib
import http.server
import re
import threading
import time
from pathlib import Path

import pytest

from coplay.play.recording import load
from tests.browser import CHROMIUM_ARGS, Server, chromium_path, open_seat, play_with_keys, session_folder, wait_phase
from tests.proxy import documented_site, free_port, nginx, upstream_port

pytestmark = [pytest.mark.timeout(240), pytest.mark.slow]
SHORT = ["--max-frames", "10", "--trials", "1"]
FOREIGN = "evil.example"


@pytest.fixture(scope="module")
def chromium():
    """A Chromium in which ``evil.example`` resolves to this machine: the state a DNS rebinding leaves."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        args = [*CHROMIUM_ARGS, f"--host-resolver-rules=MAP {FOREIGN} 127.0.0.1"]
        browser = playwright.chromium.launch(executable_path=chromium_path(), args=args)
        try:
            yield browser
        finally:
            browser.close()


@contextlib.contextmanager
def foreign_site(html: str):
    """A site of its own on loopback that serves ``html``; its port. (A page that came from no address at all,
    Playwright's ``route``, may not reach loopback in Chromium, which would hide what the server does.)"""

    class Page(http.server.BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802 (the standard library's name)
            body = html.encode()
            self.send_response(200)
            self.send_header("content-type", "text/html")
            self.send_header("content-length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args):
            pass

    site = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Page)
    thread = threading.Thread(target=site.serve_forever, daemon=True)
    thread.start()
    try:
        yield site.server_address[1]
    finally:
        site.shutdown()
        site.server_close()


def session_folders(out: Path) -> list[str]:
    return sorted(p.name for p in out.iterdir() if re.fullmatch(r"[0-9a-f]{12}", p.name))


def test_a_foreign_site_reaches_no_session_by_rebinding_framing_or_websocket(chromium, tmp_path):
    with Server(tmp_path, "--partner", "zero", *SHORT) as server:
        port = int(re.search(r":(\d+)/", server.url).group(1))
        page = chromium.new_page()
        # A rebound name: the page would be same-origin with the server, and is refused before it gets anything.
        answer = page.goto(f"http://{FOREIGN}:{port}/")
        assert answer.status == 400 and "/s/" not in page.content()
        # A foreign page (served from the foreign name on another port) frames the game and opens its channel.
        mint = page.request.get(server.url, max_redirects=0)
        sid = re.search(r"/s/([0-9a-f]{12})/", mint.headers["location"]).group(1)
        attack = f"""<!doctype html><iframe id="f" src="http://127.0.0.1:{port}/s/{sid}/tilt_y"></iframe>
            <script>
              window.closes = [];
              const ws = new WebSocket("ws://127.0.0.1:{port}/ws/{sid}/tilt_y");
              ws.onmessage = (e) => window.closes.push("message");
              ws.onclose = (e) => window.closes.push(e.code);
            </script>"""
        with foreign_site(attack) as foreign_port:
            page.goto(f"http://{FOREIGN}:{foreign_port}/")
            page.wait_for_function("window.closes.length > 0", timeout=30_000)
            assert page.evaluate("window.closes") == [4403]  # ORIGIN, and no message before it
            time.sleep(2)  # time for a framed game page to have connected, had it loaded
            framed = page.frames[1]
            assert framed.url.startswith("chrome-error://") or framed.evaluate("typeof window.coplay") == "undefined"
        assert session_folders(tmp_path) == []  # neither the frame nor the socket made a session
        page.close()
        # The same page on the server's own origin plays: the checks above refused the foreign site, not the page.
        own = open_seat(chromium, server.url)
        assert own.errors == [] and own.refused == []
        assert len(session_folders(tmp_path)) == 1
        own.close()


def test_a_whole_trial_through_nginx_under_a_root_path(chromium, tmp_path):
    listen = free_port()
    public = f"http://127.0.0.1:{listen}/maze/"
    args = ["--partner", "scripted:expert", "--public-url", public, "--forwarded-allow-ips", "127.0.0.1", *SHORT]
    with Server(tmp_path / "out", *args) as server:
        assert server.url.startswith(public + "?token=")  # the URL printed is the proxy's, with its token
        site = documented_site("serve.md", "nginx", listen, {"127.0.0.1:8000": upstream_port(server)})
        with nginx(tmp_path / "nginx", site, listen):
            page = open_seat(chromium, server.url)
            assert re.match(rf"{re.escape(public)}s/[0-9a-f]{{12}}/tilt_y\?token=", page.url)  # under the prefix
            assert play_with_keys(page) in ("done", "waiting")
            wait_phase(page, "done")
            assert page.errors == [] and page.refused == []
            folder = session_folder(page.url, tmp_path / "out")
    (trial,) = load(folder / "recording").trials
    assert trial.complete and trial.entry["frames"] >= 1
    assert sum(not row["held"] for row in trial.frame_inputs("tilt_y")) >= 0.5 * trial.entry["frames"]
