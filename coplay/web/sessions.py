"""Browser sessions: each a ``LiveSession`` on a ``PacedTray`` in a thread of its own, and the hub that holds them.

A session is what one visitor (or one pair, with ``--seat both``) plays: its own env, partner, recording and
folder (``OUT/<session id>``). Its thread plays the session's plan (``coplay.live``); the web server's event loop
feeds its seats' ``SeatLink``s and carries what the session says to the pages. The operator's command line makes
the plan: no page can name a file, a partner or a protocol.

Between trials a session waits for its people (Space on the page); a page that goes away ends the trial in
progress as ``disconnected`` and the session waits for it to come back. A server stopped (Ctrl-C) cuts the trial in
progress short (recorded so); ``coplay serve --resume`` plays it again, and every completed trial stays.
"""

from __future__ import annotations

import logging
import re
import secrets
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from coplay.clock.timing import COUNTDOWN_BEEPS, DEFAULT_TIMING
from coplay.core.config import MazeConfig, config_to_dict
from coplay.core.errors import ConfigError
from coplay.env import MazeEnv
from coplay.live import PLAN_FILE, LivePlan, LiveSession
from coplay.live.summary import TrialSummary
from coplay.physics.paced_tray import PacedTray, Stopped
from coplay.play.partner import InputInfo
from coplay.web.messages import Countdown, ServerMessage, State, Status, Welcome
from coplay.web.seat_phases import SeatPhases
from partners.link import SeatLink

log = logging.getLogger("coplay.web")
SESSION_ID = re.compile(r"^[0-9a-f]{12}$")  # 48 random bits: a session's URL is not guessed from another's
IDLE_S = 600.0  # s: a session with no page for this long is put away (its folder stays, resumable)
MAX_MINTED = 4096  # ids handed out by visits to / that no page has connected to yet, at most
LATE_FRAME_MS = 5.0  # a frame that ends this much after its deadline counts as late


@dataclass(frozen=True)
class ServeOptions:
    """What ``coplay serve`` was told: the plan every new session plays, and where sessions go."""

    humans: tuple[str, ...]  # the people's seats
    config: MazeConfig
    out: Path
    participant: str = "browser"
    partner: str | None = None
    protocol: str | None = None
    agent: str | None = None
    trials: int = 10
    seed: int = 0
    record: Path | None = None  # each session's recording goes to record/<id>; default out/<id>/recording
    max_sessions: int = 16
    k_p: float | None = None

    def plan(self, session: str) -> LivePlan:
        humans = {seat: f"browser-human:{self.participant}" for seat in self.humans}
        record = None if self.record is None else str((self.record / session).resolve())
        return LivePlan(participant=self.participant, humans=humans,
                        protocol=self.protocol, agent=self.agent, partner=self.partner, trials=self.trials,
                        seed=self.seed, extra={"session": session, "maze": config_to_dict(self.config),
                                               "record": record})  # fmt: skip


class SessionWatcher(Protocol):
    """What an application around the sessions (an online study) is told of one, on the thread that knows it."""

    def trial_ended(self, session: WebSession, row: dict[str, Any]) -> Any:
        """A trial ended (recorded); the game thread, before its status reaches the pages. What it returns, if not
        None, is the ``CloseCode`` the pages' channels are closed with once the status has reached them."""

    def visibility(self, session: WebSession, seat: str, hidden: bool) -> None:
        """A page was hidden or shown again; the server's event loop (keep it short)."""

    def finished(self, session: WebSession) -> None:
        """The session played its plan to the end; the game thread."""


class WebSession:
    """One browser session. ``start()`` runs it in its thread; ``close()`` stops it at once (a trial is cut short).

    Its folder is ``options.out/<id>`` unless ``out`` names another; a ``watcher`` is told of its trials, its
    pages' visibility and its end."""

    def __init__(self, sid: str, plan: LivePlan, options: ServeOptions, *, resume: bool = False,
                 out: Path | None = None, watcher: SessionWatcher | None = None) -> None:  # fmt: skip
        from partners.browser import BrowserHuman

        self.id, self.plan, self.options, self.resume, self.watcher = sid, plan, options, resume, watcher
        self.out = out if out is not None else options.out / sid
        self.links = {seat: SeatLink(seat) for seat in plan.humans}
        self.stop = threading.Event()
        self.seats = SeatPhases(self.links, None if plan.protocol else plan.trials, self.stop)
        self.tray = PacedTray(options.config, publish=self._publish, fault=self.seats.fault, stop=self.stop)
        self.env = MazeEnv(backend=self.tray)
        self.humans = {seat: BrowserHuman(link, k_p=options.k_p, config=options.config, name=plan.participant,
                                          on_input=self._frame_input) for seat, link in self.links.items()}  # fmt: skip
        # Where it records is the plan's, so that a resumed session goes on recording in the same place.
        record = plan.extra.get("record")
        self.live = LiveSession(plan, self.env, self.humans, self.out, record=record, on_rest=self._rest,
                                on_trial_start=self._trial_start, on_trial_end=self._trial_end)  # fmt: skip
        self.status: Status | None = None
        self.last_state: State | None = None
        self.done = False
        self._latencies: list[float] = []  # ms, each fresh input's page-to-server time in the trial in progress
        self._made = time.monotonic()
        self.thread = threading.Thread(target=self._run, name=f"coplay-session-{sid}", daemon=True)

    # -- what a page is told ----------------------------------------------------------------------------------------
    def welcome(self, seat: str) -> Welcome:
        cfg = self.options.config
        maze = {
            "half_size": cfg.half_size, "wall_height": cfg.wall_height, "border_thickness": cfg.border_thickness,
            "inner_wall_thickness": cfg.inner_wall_thickness, "walls": [list(w) for w in cfg.walls],
            "goal": list(cfg.goal_position), "goal_radius": cfg.goal_radius, "ball_radius": cfg.ball_radius,
            "max_angle": cfg.limits.max_angle, "frame_duration": cfg.frame_duration, "max_frames": cfg.max_frames,
        }  # fmt: skip
        plan = self.plan
        other = plan.partner or (f"an agent learning ({plan.protocol})" if plan.protocol else "a person")
        timing = DEFAULT_TIMING  # the countdown is the lab's (coplay.hardware.cues)
        countdown = Countdown(beeps=COUNTDOWN_BEEPS, gap=timing.cue_gap, beep_s=timing.beep_duration)
        return Welcome(session=self.id, seat=seat, human_seats=list(plan.humans), partner=other,
                       protocol=plan.protocol, trials=None if plan.protocol else plan.trials,
                       server_time=time.time(), maze=maze, countdown=countdown)  # fmt: skip

    def greet(self, seat: str) -> list[ServerMessage]:
        """What a page (re)connecting to ``seat`` is sent first: the welcome, the phase, the last state and status."""
        messages: list[ServerMessage] = [self.welcome(seat), self.seats.of(seat)]
        messages += [m for m in (self.last_state, self.status) if m is not None]
        return messages

    @property
    def phases(self) -> dict[str, dict[str, Any]]:
        """Each seat's phase, as its page was last told it."""
        return self.seats.as_json()

    # -- the game thread's hooks ------------------------------------------------------------------------------------
    def _publish(self, wall_time: float, state: list[float], frame: int) -> None:
        self.last_state = State(t=wall_time, s=[float(v) for v in state], frame=frame, trial=self.seats.trial)
        self.seats.broadcast(self.last_state)

    def _trial_start(self, trial: int) -> None:
        self.seats.start_trial(trial)
        self._latencies.clear()

    def _frame_input(self, info: InputInfo) -> None:
        if not info.get("held") and info.get("event_time") is not None:
            self._latencies.append(1e3 * (info["arrival"] - info["event_time"]))

    def _trial_end(self, row: dict[str, Any]) -> None:
        # The watcher first: what it stores is stored before the pages see the trial's status.
        then = self.watcher.trial_ended(self, row) if self.watcher is not None else None
        self.seats.end_trial()
        late = [ms for ms in self.tray.trial_lateness if ms > LATE_FRAME_MS]
        summary = TrialSummary.after(row, self.live.history, latencies_ms=self._latencies, late_frames=len(late),
                                     tray=self.tray.stats())  # fmt: skip
        line = summary.line("input latency")
        self.status = Status(trial=summary.trial, score=summary.score, success=summary.success,
                             successes=summary.successes, trials_done=summary.trials,
                             input_latency_ms=None if summary.latency_ms is None else round(summary.latency_ms, 3),
                             late_frames=summary.late_frames, line=line)  # fmt: skip
        self.seats.broadcast(self.status)
        print(f"coplay serve: session {self.id}: {line}", file=sys.stderr, flush=True)
        summary.write(self.out)
        if then is not None:
            self.send_pages_on(then)

    def _rest(self, step: int) -> None:
        self.seats.rest()

    # -- running ----------------------------------------------------------------------------------------------------
    def start(self) -> None:
        self.thread.start()

    def _run(self) -> None:
        try:
            history = self.live.run(resume=self.resume)
        except Stopped:
            return
        except Exception as error:  # a bug or a bad file: the session ends, the server and other sessions go on
            log.exception("session %s ended with an error", self.id)
            why = f"{type(error).__name__}: {error}"
            print(f"coplay serve: session {self.id} stopped: {why}", file=sys.stderr, flush=True)
            message = "The session stopped (the operator can see why in the terminal)"
        else:
            wins = sum(bool(r["success"]) for r in history if r["kind"] in ("train", "play"))
            message = f"Session complete: {wins} successes. Thank you!"
            print(f"coplay serve: session {self.id} complete: {wins} successes", file=sys.stderr, flush=True)
            if self.watcher is not None:
                self.watcher.finished(self)
        self.done = True
        self.seats.set_all("done", message)

    def page_visibility(self, seat: str, hidden: bool) -> None:
        """A page of ``seat`` was hidden or shown again (the server's event loop)."""
        if self.watcher is not None:
            self.watcher.visibility(self, seat, hidden)

    def send_pages_on(self, code: Any) -> None:
        """Close every page's channel with ``code`` (a ``CloseCode``, such as ``NEXT``): the session goes on, and
        a page that reconnects is let in again only if its application allows."""
        for link in self.links.values():
            link.send(code)

    @property
    def has_page(self) -> bool:
        """Whether a page is connected to one of its seats now."""
        return any(link.connected for link in self.links.values())

    @property
    def idle(self) -> float:
        """Seconds since the last page left this session (0 while one is connected; since it was made if none
        ever was)."""
        if self.has_page:
            return 0.0
        left = [link.left_at for link in self.links.values() if link.left_at is not None]
        return time.monotonic() - max(left, default=self._made)

    @property
    def played(self) -> bool:
        """Whether any trial of it is recorded (a session nobody started is not worth resuming)."""
        return has_played(self.out, self.plan)

    def poke(self) -> None:
        """A page connected or asked to go on: look now rather than at the next poll."""
        self.seats.poke()

    def close(self, timeout: float = 5.0) -> None:
        self.stop.set()
        self.seats.poke()
        if self.thread.is_alive():
            self.thread.join(timeout)


class SessionHub:
    """The server's sessions: new ones made from ``options``, and with ``resume`` the unfinished ones in ``out``.

    A visit to ``/`` only mints a session's id (``mint``): the session, its thread and its folder are made when
    the first page connects to it (``open``), so that a link preview, a crawler or a reload of ``/`` leaves
    nothing behind. Only sessions with a page connected count against ``max_sessions``; a session no page has
    been at for ``idle_s`` since the last one left, or one that is done, is put away (``put_away_idle``; its
    folder stays, for ``--resume``).
    """

    def __init__(
        self,
        options: ServeOptions,
        *,
        resume: bool = False,
        idle_s: float = IDLE_S,
        slot: Slot | None = None,
        on_change: Callable[[str, str], None] | None = None,
    ) -> None:
        self.options, self.idle_s, self.slot, self.on_change = options, idle_s, slot, on_change
        self.sessions: dict[str, WebSession] = {}
        self._minted: dict[str, float] = {}  # ids handed out that no page has connected to yet: when
        self.visits = 0  # calls of mint(), full or not (the front of --workers counts the visits it sent)
        self._lock = threading.Lock()
        options.out.mkdir(parents=True, exist_ok=True)
        if resume:
            for sid in resumable(options):
                self.sessions[sid] = _resumed(sid, options)
        for session in self.sessions.values():
            session.start()

    @property
    def full(self) -> bool:
        """Whether ``max_sessions`` sessions have a page connected."""
        return sum(s.has_page for s in list(self.sessions.values())) >= self.options.max_sessions

    def mint(self) -> str | None:
        """A new session's id for a page to connect to (nothing is made yet); None when the server is full."""
        with self._lock:
            self.visits += 1
            if self.full:
                return None
            self._forget_old_ids()
            sid = self._new_id()
            while sid in self.sessions or sid in self._minted or (self.options.out / sid).exists():
                sid = self._new_id()
            self._minted[sid] = time.monotonic()
            while len(self._minted) > MAX_MINTED:  # a flood of visits forgets the oldest ids, never grows memory
                del self._minted[next(iter(self._minted))]
            return sid

    def _new_id(self) -> str:
        if self.slot is None:
            return secrets.token_hex(6)
        # One of a worker's own ids (Slot.of): the front sends its first page here before any other worker knows it.
        workers = self.slot.workers
        return f"{secrets.randbelow(2**48 // workers) * workers + self.slot.index:012x}"

    def known(self, sid: str) -> bool:
        """Whether ``sid`` is a session's, or an id minted for one that a page may still connect to."""
        if not SESSION_ID.match(sid):
            return False
        with self._lock:
            self._forget_old_ids()
            return sid in self.sessions or sid in self._minted

    def open(self, sid: str) -> WebSession | None:
        """The session a page connecting to ``sid`` joins, made (and started) if it is the first; None for an id
        that is no session's. Raises ``ServerFull`` for a new one when ``max_sessions`` have pages.

        Called on the server's event loop, which also attaches the page right after (no await between): the
        count of sessions with a page cannot be overtaken by another connection in between.
        """
        if not SESSION_ID.match(sid):
            return None
        with self._lock:
            self._forget_old_ids()
            session = self.sessions.get(sid)
            if session is not None:
                return session  # a page coming back is let in, full or not: its place was its own
            if sid not in self._minted:
                return None
            if self.full:
                raise ServerFull(sid)
            del self._minted[sid]
            session = WebSession(sid, self.options.plan(sid), self.options)
            self.sessions[sid] = session
        session.start()
        log.info("session %s started", sid)
        self._changed("opened", sid)
        return session

    def adopt(self, sid: str) -> WebSession:
        """Take over the session ``sid`` from its folder (a worker that held it was killed): it goes on at its next
        trial, and a trial the kill cut is recorded cut short (from its journal) and played again."""
        with self._lock:
            session = self.sessions.get(sid)
            if session is not None:
                return session
            folder = self.options.out / sid
            if (folder / PLAN_FILE).exists():
                session = _resumed(sid, self.options)
            else:  # opened, but killed before its plan was written: nothing of it was played
                session = WebSession(sid, self.options.plan(sid), self.options)
            self.sessions[sid] = session
        session.start()
        log.info("session %s taken over", sid)
        self._changed("opened", sid)
        return session

    def _changed(self, event: str, sid: str) -> None:
        if self.on_change is not None:
            self.on_change(event, sid)

    def _forget_old_ids(self) -> None:
        deadline = time.monotonic() - self.idle_s
        while self._minted and next(iter(self._minted.values())) < deadline:
            del self._minted[next(iter(self._minted))]

    def put_away_idle(self) -> list[str]:
        """Stop the sessions that are done or that no page has been at for ``idle_s`` (their folders stay, for
        --resume); their ids. It joins their threads: call it off the event loop."""
        gone = take_idle(self.sessions, self._lock, self.idle_s)
        for sid, session in gone.items():
            session.close()
            log.info("session %s put away (%s)", sid, "done" if session.done else "idle")
            self._changed("away", sid)
        return list(gone)

    @property
    def load(self) -> int:
        """Sessions with a page connected, and ids handed out that a page may still connect to."""
        return sum(s.has_page for s in list(self.sessions.values())) + len(self._minted)

    def stopping(self) -> None:
        """The server is stopping: every session stops now, before any of its pages is seen to go."""
        stop_sessions(self.sessions)

    def get(self, sid: str) -> WebSession | None:
        return self.sessions.get(sid) if SESSION_ID.match(sid) else None

    def close(self) -> None:
        close_sessions(self.sessions)


def stop_sessions(sessions: dict[str, WebSession]) -> None:
    """The server is stopping: every one of ``sessions`` stops now, before any of its pages is seen to go."""
    for session in list(sessions.values()):
        session.stop.set()
        session.poke()


def close_sessions(sessions: dict[str, WebSession]) -> None:
    """Stop every one of ``sessions`` at once (a trial in progress is cut short, recorded so), then join each."""
    for session in list(sessions.values()):
        session.stop.set()
    for session in list(sessions.values()):
        session.close()


def take_idle(sessions: dict[str, WebSession], lock: threading.Lock, idle_s: float) -> dict[str, WebSession]:
    """Take out of ``sessions`` (under ``lock``) those that are done or that no page has been at for ``idle_s``;
    them, to be closed (off the event loop: closing joins their threads)."""
    with lock:
        gone = {sid: s for sid, s in sessions.items() if s.done or s.idle > idle_s}
        for sid in gone:
            del sessions[sid]
    return gone


@dataclass(frozen=True)
class Slot:
    """A worker's place among ``workers`` (``coplay serve --workers``): the ids it mints are ``index`` modulo
    ``workers``, so that the front knows a new session's worker from its id alone."""

    index: int
    workers: int

    @staticmethod
    def of(sid: str, workers: int) -> int:
        return int(sid, 16) % workers


def resumable(options: ServeOptions) -> list[str]:
    """The sessions in ``options.out`` that ``--resume`` brings back: those with a trial played."""
    found = []
    for folder in sorted(options.out.iterdir()):
        if SESSION_ID.match(folder.name) and (folder / PLAN_FILE).exists():
            plan = LivePlan.load(folder)
            if has_played(folder, plan):  # one connected to and never started has nothing to go on with
                _check_plan(folder, plan, options)
                found.append(folder.name)
    return found


def has_played(out: Path, plan: LivePlan) -> bool:
    """Whether the session in ``out`` has a trial recorded, or one in progress when its process was killed."""
    folder = Path(plan.extra.get("record") or out / "recording")
    return folder.is_dir() and any(p.suffix in (".parquet", ".journal") for p in folder.glob("trial_*"))


def _plan_of(folder: Path, options: ServeOptions) -> LivePlan:
    return _check_plan(folder, LivePlan.load(folder), options)


def _check_plan(folder: Path, plan: LivePlan, options: ServeOptions) -> LivePlan:
    if plan.extra.get("session") != folder.name:
        raise ConfigError(f"{folder / PLAN_FILE}: the plan of another session")
    if plan.extra.get("maze") != config_to_dict(options.config):
        raise ConfigError(f"{folder}: this session was played on another maze; resume it with the "
                          "--preset and --max-frames it was started with")  # fmt: skip
    return plan


def _resumed(sid: str, options: ServeOptions) -> WebSession:
    return WebSession(sid, _plan_of(options.out / sid, options), options, resume=True)


class ServerFull(Exception):
    """A page came to start a session while ``max_sessions`` sessions have pages."""
