"""Synthetic participants of an online study (``coplay serve --study``): a bot that walks a participant's whole path.

A ``StudyBot`` does what a person in a browser does, over the same HTTP and WebSocket protocol: it opens the
recruitment link with its id, answers the entry check's pings and "presses" the keys, agrees to the consent page,
reads the instructions, plays each play step as a ``coplay.web.bots.Bot`` (a scripted persona on the game's
channel, until the server sends it on), answers each questionnaire (a valid answer to every item, drawn from its
seed), finishes the debrief and takes its completion code. Forms are sent as a browser sends them, with the step
they were for; the bot reads which step it is at from the page the server shows, never from its own count.

It is how the study is tested end to end without a browser (``tests/test_online_serve.py``), and how a study is
tried before people see it.
"""

from __future__ import annotations

import asyncio
import http.cookiejar
import json
import re
import time
import urllib.error
import urllib.parse
import urllib.request
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import urljoin, urlsplit

import numpy as np

from coplay.core.errors import ConfigError
from coplay.online.questions import Question
from coplay.online.study_file import Study

STEP = re.compile(r'name="step" value="([^"]*)"')
CODE = re.compile(r'id="code">([^<]+)<')
GATEWAY = (502, 503, 504)  # a proxy's answers for a process that is not there (any more)
RETRY_S = 60.0  # s: how long a bot tries to reach a server that is down
MAX_STEPS = 1000  # pages one bot may be shown before it gives up (a path that does not end is a bug)


@dataclass
class StudyBotReport:
    """What one study bot went through: each step it was shown, the trials it played, how it ended."""

    participant: str
    steps: list[str] = field(default_factory=list)
    trials: list[dict[str, Any]] = field(default_factory=list)  # each trial's status message, in order, with its part
    code: str | None = None
    ended: str = ""  # "completed", or what the last page said
    redirect: str | None = None


class _NoRedirect(urllib.request.HTTPRedirectHandler):
    def redirect_request(self, *args: Any, **kwargs: Any) -> None:
        return None


class StudyBot:
    """Participant ``participant`` of ``study`` at ``url`` (the server's base URL, with its token if any), playing
    as ``persona``; ``leave_after`` trials, it stops (closes its page) as a person who leaves would."""

    def __init__(self, url: str, study: Study, participant: str, *, persona: str = "P3", seed: int = 0,
                 recruitment: dict[str, str] | None = None, leave_after: int | None = None) -> None:  # fmt: skip
        self.url, self.study, self.participant, self.persona, self.seed = url, study, participant, persona, seed
        self.recruitment, self.leave_after = dict(recruitment or {}), leave_after
        self.rng = np.random.default_rng(seed)
        self.report = StudyBotReport(participant)
        self.cookies = http.cookiejar.CookieJar()  # the key of this participant's browser, as the server set it
        self._opener = urllib.request.build_opener(_NoRedirect, urllib.request.HTTPCookieProcessor(self.cookies))

    def _open(self, url: str, data: dict[str, Any] | None = None) -> tuple[int, str, str]:
        """(status, body, Location) of a GET, or of a POST of the form ``data``; a server that cannot be reached
        is tried again for up to ``RETRY_S`` (it may be restarting with ``--resume``)."""
        deadline = time.monotonic() + RETRY_S
        while True:
            try:
                return self._open_once(url, data)
            except (urllib.error.URLError, ConnectionError) as error:
                if isinstance(error, urllib.error.HTTPError) or time.monotonic() > deadline:
                    raise
                time.sleep(0.5)

    def _open_once(self, url: str, data: dict[str, Any] | None) -> tuple[int, str, str]:
        body = None if data is None else urllib.parse.urlencode(data, doseq=True).encode()
        origin = "{0.scheme}://{0.netloc}".format(urlsplit(url))
        request = urllib.request.Request(url, data=body, headers={"origin": origin} if body else {})
        try:
            with self._opener.open(request, timeout=30) as answer:
                return answer.status, answer.read().decode(), ""
        except urllib.error.HTTPError as answer:
            location = answer.headers.get("location") or ""
            return answer.code, answer.read().decode(errors="replace"), urljoin(url, location) if location else ""

    def _entry(self) -> str:
        parameters = {self.study.id_parameters[0]: self.participant, **self.recruitment}
        split = urlsplit(self.url)
        query = "&".join(filter(None, [split.query, urllib.parse.urlencode(parameters)]))
        return urllib.parse.urlunsplit((split.scheme, split.netloc, split.path or "/", query, ""))

    async def run(self) -> StudyBotReport:
        status, body, location = await asyncio.to_thread(self._open, self._entry())
        if status != 303:
            self.report.ended = _said(body)
            return self.report
        page = location
        for _ in range(MAX_STEPS):
            status, body, location = await asyncio.to_thread(self._open, page)
            if status in GATEWAY:  # the proxy lost the process that had this participant: a person reloads
                await asyncio.sleep(0.5)
                continue
            if status == 303 and "/s/" in urlsplit(location).path:
                self.report.steps.append("play")
                if not await self._play(page):
                    self.report.ended = "left"
                    return self.report
                continue
            found = STEP.search(body)
            if found is None:
                code = CODE.search(body)
                if code:
                    self.report.code, self.report.ended = code.group(1), "completed"
                    redirect = re.search(r'id="redirect" href="([^"]+)"', body)
                    self.report.redirect = None if redirect is None else _unescape(redirect.group(1))
                else:
                    self.report.ended = _said(body)
                return self.report
            step = _unescape(found.group(1))
            self.report.steps.append(step)
            form = await self._fill(page, step)
            status, body, _ = await asyncio.to_thread(self._open, page, form)
            if status in GATEWAY:  # sent to a process as it died: the page is asked for again (its step says)
                await asyncio.sleep(0.5)
                continue
            if status != 303:
                raise ConfigError(f"{self.participant}: the server refused the {step} form ({status}: {_said(body)})")
        raise ConfigError(f"{self.participant}: {MAX_STEPS} pages and the path has not ended")

    async def _fill(self, page: str, step: str) -> dict[str, Any]:
        if step == "screening":
            await self._answer_pings(page)
            keys = "ArrowUp,ArrowDown" if self._seat() == "tilt_x" else "ArrowLeft,ArrowRight"
            return {"step": step, "keys": keys, "screen": "1280x800"}
        if step == "consent":
            return {"step": step, "action": "agree", "agree": "yes"}
        if step in ("instructions", "debrief"):
            return {"step": step, "action": "continue"}
        name = step.split(" (", 1)[0]
        questionnaire = next(q for q in self.study.questionnaires if q.name == name)
        form: dict[str, Any] = {"step": step}
        for item in questionnaire.items:
            form[f"q_{item.id}"] = self._answer(item)
        return form

    def _cookie_header(self) -> dict[str, str]:
        """The Cookie header a browser sends with its WebSockets to this server."""
        cookies = "; ".join(f"{c.name}={c.value}" for c in self.cookies)
        return {"Cookie": cookies} if cookies else {}

    def _seat(self) -> str:
        return self.study.conditions[0].seat  # the entry check's keys only; the server's own seat is on its page

    def _answer(self, item: Question) -> Any:
        """A valid answer to ``item`` in a form's strings, drawn from the bot's seed."""
        if item.kind == "likert":
            return str(int(self.rng.integers(1, item.points + 1)))
        if item.kind == "slider":
            steps = int(round((item.high - item.low) / item.step))
            return repr(item.low + int(self.rng.integers(0, steps + 1)) * item.step)
        if item.kind == "number":
            value = self.rng.uniform(item.low, item.high)
            return str(int(round(value))) if item.whole else repr(value)
        if item.kind == "choice":
            return item.options[int(self.rng.integers(len(item.options)))]
        if item.kind == "multiple":
            return list(item.options[: max(item.fewest, 1 if item.most else 0)])
        return f"a bot's answer ({self.persona})"

    async def _answer_pings(self, page: str) -> None:
        from websockets.asyncio.client import connect

        split = urlsplit(page)
        scheme = "wss" if split.scheme == "https" else "ws"
        url = f"{scheme}://{split.netloc}{split.path}/screen" + (f"?{split.query}" if split.query else "")
        async with connect(url, origin=f"{split.scheme}://{split.netloc}", open_timeout=30,  # type: ignore[arg-type]
                           additional_headers=self._cookie_header()) as ws:  # fmt: skip
            async for text in ws:
                message = json.loads(text)
                if message["type"] == "ping":
                    await ws.send(json.dumps({"type": "pong", "id": message["id"], "t": time.time() * 1e3}))
                elif message["type"] == "measured":
                    return

    async def _play(self, page: str) -> bool:
        """Play the play step the server sends ``page`` to, until it sends the bot on; False if the bot left."""
        from coplay.web.bots import Bot

        played = len(self.report.trials)
        limit = None if self.leave_after is None else max(self.leave_after - played, 0)
        deadline = time.monotonic() + RETRY_S
        while True:
            bot = Bot(page, self.persona, trials=limit, seed=self.seed * 1000 + played, maze=self.study.preset,
                      reconnect=True, headers=self._cookie_header)  # fmt: skip
            try:
                report = await bot.run()
                break
            except ConfigError as error:  # the server went before the bot reached its game: it may be restarting
                if "cannot reach" not in str(error) or time.monotonic() > deadline:
                    raise
                await asyncio.sleep(0.5)
        part = report.session.rpartition("~")[2]
        seen = {(t["part"], t["trial"]) for t in self.report.trials}
        # A page coming back to a part is greeted with its last status again: each trial is counted once.
        self.report.trials += [{**t, "part": part} for t in report.trials if (part, t["trial"]) not in seen]
        return not (self.leave_after is not None and len(self.report.trials) >= self.leave_after)


def _said(body: str) -> str:
    found = re.search(r'class="message"[^>]*>([^<]*)<', body)
    return _unescape(found.group(1)) if found else body[:200]


def _unescape(text: str) -> str:
    import html

    return html.unescape(text)


async def run_study_bots(bots: list[StudyBot], *, stagger: float = 0.1) -> list[StudyBotReport]:
    """Run ``bots`` at once, started ``stagger`` s apart; their reports."""

    async def start(number: int, bot: StudyBot) -> StudyBotReport:
        await asyncio.sleep(number * stagger)
        return await bot.run()

    return list(await asyncio.gather(*(start(n, bot) for n, bot in enumerate(bots))))
