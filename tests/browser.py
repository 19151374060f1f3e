"""What the browser tests and benchmarks/browser_latency.py share: a `coplay serve` process and a headless Chromium.

The browser is Debian's ``chromium`` package, driven by Playwright (nothing downloads a browser). Without it the
tests fail, naming what to install: a browser test that cannot run is not skipped.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

CHROMIUM_ARGS = ["--no-sandbox", "--autoplay-policy=no-user-gesture-required"]
URL = re.compile(r"open (https?://\S+)")


def chromium_path() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        raise RuntimeError("the browser tests need Debian's chromium: apt-get install -y chromium (.ci/run does)")
    return path


@contextmanager
def browser() -> Iterator[object]:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        chromium = playwright.chromium.launch(executable_path=chromium_path(), args=CHROMIUM_ARGS)
        try:
            yield chromium
        finally:
            chromium.close()


class Server:
    """``coplay serve ARGS`` in a process of its own, on a free port; ``url`` is what it printed."""

    def __init__(self, out: Path, *args: str, cpu: int | None = None) -> None:
        command = [sys.executable, "-m", "coplay.cli", "serve", "--port", "0", "--out", str(out), *args]
        if cpu is not None:
            command = ["taskset", "-c", str(cpu), *command]
        self.out = out
        out.mkdir(parents=True, exist_ok=True)
        self.log = (out / "serve.stderr").open("a")  # what the server said, for a failure's post-mortem
        self.process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                        env={**os.environ, "PYTHONUNBUFFERED": "1"})  # fmt: skip
        self.stderr: list[str] = []
        self._drain = threading.Thread(target=self._read_stderr, daemon=True)
        self._drain.start()
        line = self.process.stdout.readline()
        match = URL.search(line)
        if match is None:
            self.process.kill()
            self.process.wait(10)
            self._drain.join(5)
            raise RuntimeError(f"coplay serve did not start: {line!r}\n{''.join(self.stderr)}")
        self.url = match.group(1)

    def _read_stderr(self) -> None:
        for line in self.process.stderr:
            self.stderr.append(line)
            self.log.write(line)
            self.log.flush()

    def stop(self, sig: int = signal.SIGTERM) -> int:
        if self.process.poll() is None:
            self.process.send_signal(sig)
        code = self.process.wait(30)
        self._drain.join(5)
        return code

    def __enter__(self) -> Server:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def wait_phase(page, *phases: str, timeout: float = 60) -> str:
    """Wait until the page's phase is one of ``phases``; the phase."""
    wanted = list(phases)
    page.wait_for_function("(wanted) => wanted.includes(window.coplay && window.coplay.phase)", arg=wanted,
                           timeout=1e3 * timeout)  # fmt: skip
    return page.evaluate("window.coplay.phase")


def session_folder(page_url: str, out: Path) -> Path:
    match = re.search(r"/s/([0-9a-f]{12})", page_url)
    assert match, page_url
    return out / match.group(1)


def open_seat(chromium, url):
    """A new page on ``url``, once it waits for Space; ``page.errors`` and ``page.refused`` (CSP) collect."""
    page = chromium.new_page(viewport={"width": 900, "height": 700})
    errors, refused = [], []
    page.on("pageerror", lambda error: errors.append(str(error)))
    # What the page's Content-Security-Policy refused: Chromium says so on the console.
    page.on("console", lambda m: refused.append(m.text) if "Content Security Policy" in m.text else None)
    page.goto(url)
    wait_phase(page, "waiting")
    page.errors, page.refused = errors, refused
    return page


def play_with_keys(page, keys=("ArrowRight", "ArrowLeft")):
    """Press Space, then hold the keys in turn until the trial is over; the phase it ends in."""
    page.keyboard.press("Space")
    wait_phase(page, "playing", timeout=30)
    turn = 0
    while page.evaluate("window.coplay.phase") == "playing":
        key = keys[turn % len(keys)]
        page.keyboard.down(key)
        page.wait_for_timeout(700)
        page.keyboard.up(key)
        turn += 1
    return page.evaluate("window.coplay.phase")
