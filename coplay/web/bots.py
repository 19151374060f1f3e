"""Synthetic participants for ``coplay serve``: scripted personas that speak the page's own WebSocket protocol.

A bot does what ``play.js`` does, from Python and without a browser: it visits the server's URL (token and all),
follows the redirect to its seat's page, opens the seat's channel with the page's Origin, answers the clock pings,
presses ready when the session waits, and steers each trial as a scripted persona (``partners.scripted``) would:
it takes each frame's last state as the persona's observation and sends the persona's handheld angle as its
intent, within the page's own limit (the welcome's ``input.max_intent``). The server applies it through the
person's P-law, as it would a person's.

The server takes the intents for a frame at the deadline of the one before, the moment it sends that frame's last
state; an answer to it is taken a frame later. A bot's persona therefore reacts one frame sooner than the persona
does (its ``reaction_delay`` less the frame, where it has that much), and steers from the first state of each
frame. With the persona's gain equal to the server's ``--k-p`` (the maze's ``human_gain`` for both by default)
a bot then plays, frame for frame, the trials ``coplay play`` plays with the same persona and seeds.

Bots make load tests cheap (a connection each, no browser) and test the pipeline end to end
(``tests/test_bots.py``, ``benchmarks/browser_latency.py``).
"""

from __future__ import annotations

import asyncio
import json
import ssl
import time
import urllib.error
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import urljoin, urlsplit

import numpy as np

from coplay.core.config import MazeConfig, preset
from coplay.core.errors import ConfigError

DEVICE = "bot"
RECONNECT_S, RECONNECT_MAX_S = 0.25, 4.0  # s: the first wait before opening a channel again, and the longest


@dataclass
class BotReport:
    """What one bot saw: its session, the status of each trial it played, and how it ended."""

    session: str = ""
    trials: list[dict[str, Any]] = field(default_factory=list)  # each trial's status message
    intents: int = 0
    starts: int = 0  # trials started (the tray reset); each gives the persona its seed (persona_seed)
    extra_delay: float = 0.0  # s: how much later than its persona it plays (its reaction beyond one frame's)
    closed: str = ""  # why the channel ended: "done", "enough", "duration", or the close code and reason
    reconnects: int = 0  # channels opened again after a drop, a reload or a server's worker that died


def persona_seed(bot_seed: int, trial: int) -> int:
    """The seed of a bot's persona in the ``trial``-th trial it starts (a test plays the same persona locally)."""
    return bot_seed * 100_003 + trial


class _NoRedirect(urllib.request.HTTPRedirectHandler):
    def redirect_request(self, *args: Any, **kwargs: Any) -> None:
        return None  # the redirect is read, not followed: its Location is the seat's page


def seat_page(url: str, context: ssl.SSLContext | None = None, headers: dict[str, str] | None = None) -> str:
    """The seat page a visit to ``url`` is sent to (a new session's id; the token kept)."""
    opener = urllib.request.build_opener(_NoRedirect, urllib.request.HTTPSHandler(context=context))
    try:
        opener.open(urllib.request.Request(url, headers=headers or {}), timeout=30)
    except urllib.error.HTTPError as answer:
        location = answer.headers.get("location")
        if answer.code == 303 and location:
            return urljoin(url, location)
        said = answer.read(200).decode(errors="replace")
        raise ConfigError(f"{url}: the server answered {answer.code} ({said})") from None
    except (urllib.error.URLError, OSError) as error:
        raise ConfigError(f"{url}: cannot reach the server ({getattr(error, 'reason', error)})") from None
    raise ConfigError(f"{url}: no redirect to a seat's page (a --seat both server sends a pair's page)")


def socket_url(page: str) -> str:
    """The channel of a seat page ``ROOT/s/{session}/{seat}?query``: ``ROOT/ws/{session}/{seat}?query``."""
    parts = urlsplit(page)
    root, _, rest = parts.path.rpartition("/s/")
    scheme = "wss" if parts.scheme == "https" else "ws"
    return f"{scheme}://{parts.netloc}{root}/ws/{rest}" + (f"?{parts.query}" if parts.query else "")


class Bot:
    """One synthetic participant playing ``persona`` at ``url`` for ``trials`` trials (None: until the session is
    done) or ``duration`` seconds, whichever ends first. ``maze`` is the server's (``--preset``, with the
    welcome's ``max_frames``); ``on_trial(report, status)`` hears each trial's end."""

    def __init__(
        self,
        url: str,
        persona: str,
        *,
        trials: int | None = None,
        duration: float | None = None,
        seed: int = 0,
        maze: str = "paper",
        context: ssl.SSLContext | None = None,
        on_trial: Callable[[BotReport, dict[str, Any]], None] | None = None,
        reconnect: bool = False,
        headers: Callable[[], dict[str, str]] | None = None,
    ) -> None:
        from partners.scripted import PERSONAS

        if persona not in PERSONAS:
            raise ConfigError(f"unknown persona {persona!r}; known: {', '.join(PERSONAS)}")
        self.url, self.persona, self.trials, self.duration, self.seed = url, persona, trials, duration, seed
        self.maze, self.context, self.on_trial, self.reconnect = maze, context, on_trial, reconnect
        self.headers = headers  # more headers for the channel, asked anew at each connection (a study's cookie)
        self.report = BotReport()
        self._ws: Any = None
        self._again = False  # the bot itself closed its channel (a reload): open it again

    async def run(self) -> BotReport:
        """Play until done. With ``reconnect``, a channel that ends for any reason but one of the server's final
        ``CloseCode``s is opened again, as the page does (a dropped connection, a worker that died)."""
        from websockets.asyncio.client import connect
        from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidStatus

        from coplay.web.messages import CloseCode

        page = await asyncio.to_thread(seat_page, self.url, self.context, self.headers() if self.headers else None)
        parts = urlsplit(page)
        self.report.session = parts.path.rstrip("/").split("/")[-2]
        ends = None if self.duration is None else time.monotonic() + self.duration
        origin = f"{parts.scheme}://{parts.netloc}"
        tls = self.context if parts.scheme == "https" else None
        final = {int(code) for code in CloseCode}
        wait = RECONNECT_S
        while True:
            self._again = False
            try:
                more = self.headers() if self.headers is not None else None
                async with connect(socket_url(page), origin=origin, ssl=tls, open_timeout=30, max_size=2**20,  # type: ignore[arg-type]
                                   additional_headers=more) as ws:  # fmt: skip
                    self._ws, wait = ws, RECONNECT_S
                    await self._play(ws, ends)
                    return self.report
            except ConnectionClosed as closed:
                received = closed.rcvd
                self.report.closed = "closed" if received is None else f"closed {received.code}: {received.reason}"
                if received is not None and received.code in final and not self._again:
                    return self.report
            except (OSError, InvalidHandshake, TimeoutError) as error:  # refused while a worker is replaced
                if isinstance(error, InvalidStatus) or not self.reconnect:
                    raise
                self.report.closed = f"cannot connect: {error}"
            finally:
                self._ws = None
            if not (self.reconnect or self._again) or (ends is not None and time.monotonic() > ends):
                return self.report
            await asyncio.sleep(wait)
            wait = min(2 * wait, RECONNECT_MAX_S)
            self.report.reconnects += 1

    async def reload(self) -> None:
        """Close the channel as a page being reloaded does (1001), and open it again."""
        if self._ws is not None:
            self._again = True
            await self._ws.close(1001, "reload")

    def drop(self) -> None:
        """Drop the connection without a close frame (a network that went away); with ``reconnect`` it comes back."""
        if self._ws is not None:
            self._ws.transport.abort()

    async def _play(self, ws: Any, ends: float | None) -> None:
        person, seat, max_intent = None, "", 0.0
        frame, last = -1, None  # the frame in progress, and the last state of it seen
        while True:
            timeout = None if ends is None else max(0.0, ends - time.monotonic())
            try:
                text = await asyncio.wait_for(ws.recv(), timeout)
            except TimeoutError:
                self.report.closed = "duration"
                return
            message = json.loads(text)
            kind = message["type"]
            if kind == "welcome":
                seat, max_intent = message["seat"], float(message["input"]["max_intent"])
                person = self._person(message["maze"])
            elif kind == "ping":
                await ws.send(json.dumps({"type": "pong", "id": message["id"], "t": time.time() * 1e3}))
            elif kind == "phase" and message["phase"] == "done":
                self.report.closed = "done"
                return
            elif kind == "phase" and message["phase"] in ("waiting", "rest"):  # Space, as a person presses it
                if self.trials is not None and len(self.report.trials) >= self.trials:
                    self.report.closed = "enough"
                    return
                await ws.send('{"type": "ready"}')
            elif kind == "status":
                self.report.trials.append(message)
                if self.on_trial is not None:
                    self.on_trial(self.report, message)
            elif kind == "state" and person is not None:
                # Frame 0 is a trial's start (the tray just reset); frame f's states come during it, its last at
                # its deadline, when the server takes the intents for frame f + 1. An intent answering that last
                # state arrives during frame f + 1 and is taken for f + 2: the persona plays one frame less
                # late (_person), and what it sees at the first state of frame f is the end of frame f - 1.
                if message["frame"] == 0 and last is not None and message["t"] == last["t"]:
                    continue  # the start again: a page is greeted with the last state, which may be the one sent
                if message["frame"] == 0:
                    person.reset(seat, seed=persona_seed(self.seed, self.report.starts))
                    self.report.starts += 1
                    await self._steer(ws, person, message, max_intent)  # frame 1's, in before it starts
                    frame, last = 0, message
                elif last is not None and message["frame"] > frame:
                    await self._steer(ws, person, last, max_intent)  # frame f + 1's, from frame f - 1's end
                    frame, last = message["frame"], message
                elif last is not None:
                    last = message

    async def _steer(self, ws: Any, person: Any, state: dict[str, Any], max_intent: float) -> None:
        person.act(np.asarray(state["s"], dtype=np.float32))
        intent = min(max(float(person.step_info()["intent"] or 0.0), -max_intent), max_intent)
        await ws.send(json.dumps({"type": "intent", "angle": intent, "t": time.time() * 1e3, "device": DEVICE}))
        self.report.intents += 1

    def _person(self, maze: dict[str, Any]) -> Any:
        """The persona, one frame less late than it is: the web's frame of latency is its own to make up."""
        import dataclasses

        from partners.scripted import PERSONAS, ScriptedHuman

        config = self._config(maze)
        persona = PERSONAS[self.persona]
        hidden = min(persona.reaction_delay, config.frame_duration)
        self.report.extra_delay = config.frame_duration - hidden  # what a persona faster than a frame cannot hide
        quicker = dataclasses.replace(persona, reaction_delay=persona.reaction_delay - hidden)
        return ScriptedHuman(quicker, config=config)

    def _config(self, maze: dict[str, Any]) -> MazeConfig:
        """The server's maze: ``self.maze``'s preset with the welcome's trial length, checked against the welcome."""
        config = preset(self.maze, max_frames=int(maze["max_frames"]))
        ours = {"goal": list(config.goal_position), "walls": [list(w) for w in config.walls],
                "frame_duration": config.frame_duration, "half_size": config.half_size}  # fmt: skip
        theirs = {key: maze[key] for key in ours}
        if json.loads(json.dumps(ours)) != theirs:
            raise ConfigError(f"the server's maze is not the {self.maze!r} preset: {theirs} (give --preset)")
        return config


async def run_bots(bots: list[Bot], *, stagger: float = 0.05) -> list[BotReport]:
    """Run ``bots`` at once, each on its own connection, started ``stagger`` s apart; their reports."""

    async def start(number: int, bot: Bot) -> BotReport:
        await asyncio.sleep(number * stagger)
        return await bot.run()

    return list(await asyncio.gather(*(start(n, bot) for n, bot in enumerate(bots))))
