"""The web app of ``coplay serve --study``: a participant's path as pages, and the researcher's dashboard.

Routes (under ``--root-path``):

- ``/?<id parameter>=...``: the recruitment link; lets the participant in (``StudyServer.enter``) and sends them to
- ``/p/{participant}``: always the step that is theirs now (the database says which). ``GET`` shows it, ``POST``
  submits it (a form names the step it was for: a stale or replayed one is refused, nothing stored); a play step
  sends them to ``/s/{participant}~{part}/{seat}``, the game's page, whose channel ``/ws/...`` is served only while
  that part is their step; the server sends the page back here when the part is over (``CloseCode.NEXT``);
- ``/p/{participant}/screen``: the WebSocket the entry check's pings go over;
- ``/dashboard?key=KEY``: participants by state, condition and trial, scores, marks and exclusions, the balance, and
  closing the study (``POST /dashboard/close``), behind a key of its own.

Every request passes ``coplay.web.gate.Gate`` (Host, Origin, the token) as ``coplay serve``'s do. Forms must come
from this server's own pages: a ``POST`` whose ``Origin`` is another site's is refused.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import json
import logging
import secrets
import statistics
import time
from collections.abc import Awaitable, Callable
from typing import Any
from urllib.parse import parse_qsl, quote, urlsplit

from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import HTMLResponse, RedirectResponse, Response
from starlette.routing import Route, WebSocketRoute
from starlette.types import ASGIApp
from starlette.websockets import WebSocket, WebSocketDisconnect

from coplay.online.database import ACTIVE, ENDED, StudyClosed, StudyDataError, StudyFull, check_participant_id
from coplay.online.part_plans import part_seat
from coplay.online.participant_path import Step, trials_wanted
from coplay.online.questions import AnswerError, form_answer
from coplay.web.gate import LOOPBACK_NAMES, AllowedHosts, Gate, csp
from coplay.web.messages import MAX_PING_ID, CloseCode, Measured, MessageError, Ping, PongMessage, parse
from coplay.web.server import _query, _root, close, play_html, serve_seat, static_routes, sweeping
from coplay.web.sessions import ServerFull
from coplay.web.study_server import StudyServer, session_id, split_session_id

log = logging.getLogger("coplay.web")
FORM_MAX = 256 * 1024  # bytes of one submitted form
FIELDS_MAX = 2000  # fields of one submitted form
PINGS, PING_TIMEOUT_S = 10, 3.0  # the entry check's pings, one at a time, and how long one may take
REDIRECT_AFTER_S = 5  # the completion page goes on to the recruitment site after this
KEYS = {"tilt_y": ("ArrowLeft", "ArrowRight"), "tilt_x": ("ArrowUp", "ArrowDown")}  # the entry check's, per seat
TITLES = {"consent": "Consent", "instructions": "Instructions", "debrief": "Debrief"}


def make_study_app(server: StudyServer, *, token: str | None = None, hosts: AllowedHosts | None = None,
                   dashboard_key: str) -> ASGIApp:  # fmt: skip
    """The app serving ``server``'s study; the dashboard needs ``dashboard_key``."""
    import jinja2
    import markdown

    study, db = server.study, server.db
    templates = jinja2.Environment(loader=jinja2.PackageLoader("coplay.web", "templates"), autoescape=True)
    # The study's own pages: its researcher's Markdown (raw HTML in it is theirs to write; the CSP lets no script in).
    pages_html = {name: markdown.markdown(page.text, extensions=["extra", "sane_lists"])
                  for name, page in study.pages.items()}  # fmt: skip

    def render(request: Request, name: str, *, status: int = 200, **values: Any) -> HTMLResponse:
        body = templates.get_template(name).render(root=_root(request), query=_query(request), study=study.name,
                                                   **values)  # fmt: skip
        headers = {"content-security-policy": csp(forms=True), "cache-control": "no-store"}
        return HTMLResponse(body, status_code=status, headers=headers)

    def say(request: Request, title: str, message: str, status: int = 200, link: str | None = None,
            link_text: str = "") -> HTMLResponse:  # fmt: skip
        return render(request, "message.html", status=status, title=title, message=message, link=link,
                      link_text=link_text)  # fmt: skip

    def here(request: Request, participant: str) -> str:
        return f"{_root(request)}/p/{quote(participant)}{_query(request)}"

    def ask(function: Callable[..., Any], *args: Any) -> Awaitable[Any]:
        """The database is asked off the event loop: a commit waits for the disk."""
        return run_in_threadpool(function, *args)

    # -- the participant -------------------------------------------------------------------------------------------
    async def enter(request: Request) -> Response:
        parameters = {k: v for k, v in request.query_params.items() if k != "token"}
        given = parameters.get(study.id_parameters[0], "")
        try:
            participant, key = await ask(server.enter, parameters, request.cookies.get(cookie_name(given)))
        except StudyClosed:
            return say(request, "The study is closed", "This study takes no new participants now. Thank you for "
                       "your interest.")  # fmt: skip
        except StudyFull:
            return say(request, "The study is full", "This study has all the participants it needs. Thank you for "
                       "your interest.")  # fmt: skip
        except StudyDataError as error:
            return say(request, "This link cannot be used", str(error), status=400)
        answer = RedirectResponse(here(request, participant), status_code=303)
        if key is not None:  # this browser, and only it, acts for the participant from now on
            answer.set_cookie(cookie_name(participant), key, max_age=int(60 * study.time_limit_minutes) + 86_400,
                              path=_root(request) + "/", secure=request.url.scheme == "https", httponly=True,
                              samesite="lax")  # fmt: skip
        return answer

    async def where(request: Request, participant: str) -> tuple[str, Any, Step | None] | Response:
        try:
            check_participant_id(participant)
            if not await ask(server.allowed, participant, request.cookies.get(cookie_name(participant))):
                return say(request, "Open your link", "This browser does not hold this participant's place in the "
                           "study: open the link your recruitment site gave you.", status=403)  # fmt: skip
            row, step = await ask(server.where, participant)
        except StudyDataError as error:
            return say(request, "Unknown participant", str(error), status=404)
        return participant, row, step

    async def step_page(request: Request) -> Response:
        found = await where(request, request.path_params["participant"])
        if isinstance(found, Response):
            return found
        participant, row, step = found
        if request.method == "POST":
            return await submit(request, participant, row, step)
        return show(request, participant, row, step)

    def show(request: Request, participant: str, row: Any, step: Step | None, *, status: int = 200,
             **values: Any) -> Response:  # fmt: skip
        action = here(request, participant)
        if step is None:
            words = {"excluded": "This study has ended for you", "timed_out": "The time for this study is over",
                     "left": "You have left the study"}  # fmt: skip
            return say(request, words.get(row.state, "This study has ended for you"),
                       f"{row.reason}. Nothing more is asked of you: you may close this page.")  # fmt: skip
        if step.kind == "play":
            part = step.part or ""
            seat = part_seat(study, row.order, part)
            where = f"{_root(request)}/s/{quote(session_id(participant, part))}/{seat}{_query(request)}"
            return RedirectResponse(where, status_code=303)
        if step.kind == "screening":
            seat = part_seat(study, row.order, row.order[0])
            return render(request, "screening.html", status=status, title="Before we start", action=action,
                          step=step.name, keys=KEYS[seat], **values)  # fmt: skip
        if step.kind in TITLES:
            return render(request, "page.html", status=status, title=TITLES[step.kind], action=action,
                          step=step.name, kind=step.kind, page_html=pages_html[step.kind], **values)  # fmt: skip
        if step.kind == "questionnaire":
            questionnaire = next(q for q in study.questionnaires if q.name == step.questionnaire)
            values.setdefault("values", {})
            values.setdefault("errors", {})
            return render(request, "questionnaire.html", status=status, title="A few questions", action=action,
                          step=step.name, items=questionnaire.items, **values)  # fmt: skip
        code = row.completion_code
        if code is None:  # every step done, the code not given (a database from before it was one transaction)
            return say(request, "Almost done", "Your completion code is being made: reload this page.", status=503)
        redirect = study.redirect.replace("{code}", quote(code)) if study.redirect else None
        return render(request, "complete.html", title="Complete", code=code, redirect=redirect,
                      redirect_after=REDIRECT_AFTER_S)  # fmt: skip

    async def submit(request: Request, participant: str, row: Any, step: Step | None) -> Response:
        origin = request.headers.get("origin")
        if origin and origin != "null" and urlsplit(origin).netloc != request.headers.get("host"):
            return say(request, "Refused", "a form of another site may not be sent here", status=403)
        form = await read_form(request)
        if form is None:
            return say(
                request, "Refused", f"a form of at most {FORM_MAX} bytes and {FIELDS_MAX} fields is wanted", status=413
            )
        if step is None or form.get("step", [""])[0] != step.name:
            # Out of turn: a second tab, the back button, a replayed or forged request. Nothing is stored.
            return say(request, "This page was out of date", "Nothing was changed. Go on from where you are now.",
                       status=409, link=here(request, participant), link_text="Continue")  # fmt: skip
        action = form.get("action", [""])[0]
        if step.kind == "screening":
            return await screened(request, participant, row, step, form)
        if step.kind == "consent":
            if action == "decline":
                await ask(server.end, participant, "left", "declined consent")
            elif form.get("agree") != ["yes"]:
                return show(request, participant, row, step, status=422, error="Tick the box to agree, or choose "
                            "“I do not agree”.")  # fmt: skip
            else:
                await ask(db.record_event, participant, "consented", {"page": study.pages["consent"].sha256})
        elif step.kind == "instructions":
            await ask(db.record_event, participant, "instructed", {"page": study.pages["instructions"].sha256})
        elif step.kind == "questionnaire":
            questionnaire = next(q for q in study.questionnaires if q.name == step.questionnaire)
            answers, errors = {}, {}
            for item in questionnaire.items:
                try:
                    answers[item.id] = item.check(form_answer(item, form.get(f"q_{item.id}", [])))
                except AnswerError as error:
                    errors[item.id] = str(error).split(": ", 1)[-1]
            if errors:
                given = {item.id: form.get(f"q_{item.id}", []) for item in questionnaire.items}
                return show(request, participant, row, step, status=422, values=given, errors=errors)
            try:
                await ask(db.store_answers, participant, questionnaire.name, step.occasion, answers)
            except StudyDataError as error:
                return say(request, "Refused", str(error), status=409, link=here(request, participant),
                           link_text="Continue")  # fmt: skip
        elif step.kind == "debrief":
            debriefed = {"page": study.pages["debrief"].sha256}
            await ask(functools.partial(db.complete, participant, trials_wanted=trials_wanted(study, row.order),
                                        debriefed=debriefed))  # fmt: skip
        return RedirectResponse(here(request, participant), status_code=303)

    async def screened(request: Request, participant: str, row: Any, step: Step,
                       form: dict[str, list[str]]) -> Response:  # fmt: skip
        measured = await ask(db.events, participant, "round_trip")
        if not measured:
            return show(request, participant, row, step, status=409, error="Your connection is still being "
                        "measured: wait for its tick, then continue.")  # fmt: skip
        round_trip = measured[0]["median_ms"]  # the first: measuring again until one passes does not help
        seat = part_seat(study, row.order, row.order[0])
        keys = form.get("keys", [""])[0].split(",")
        if not all(key in keys for key in KEYS[seat]):
            return show(request, participant, row, step, status=422, error="Press both keys first.")
        facts = {"round_trip_ms": round_trip, "keys": keys[:4], "screen": form.get("screen", [""])[0][:32],
                 "user_agent": request.headers.get("user-agent", "")[:300]}  # fmt: skip
        limit = study.max_round_trip_ms
        if limit is not None and round_trip > limit:
            # Kept as an event that does not pass the step: a kill before the exclusion lets no one through.
            await ask(db.record_event, participant, "screening_failed", facts)
            await ask(server.end, participant, "excluded", f"a round trip of {round_trip:.0f} ms, over the study's "
                      f"{limit:g} ms")  # fmt: skip
        else:
            await ask(db.record_event, participant, "screened", facts)
        return RedirectResponse(here(request, participant), status_code=303)

    async def screen_channel(websocket: WebSocket) -> None:
        participant = websocket.path_params["participant"]
        await websocket.accept()
        try:
            check_participant_id(participant)
            if not await ask(server.allowed, participant, websocket.cookies.get(cookie_name(participant))):
                raise StudyDataError("this browser does not hold the participant's place")
            _, step = await ask(server.where, participant)
        except StudyDataError:
            await close(websocket, CloseCode.UNKNOWN)
            return
        if step is None or step.kind != "screening":
            await close(websocket, CloseCode.NEXT)
            return
        samples = []
        try:
            for _ in range(PINGS):
                # A random id per ping, sent one at a time: a pong sent before its ping cannot name it.
                number, sent = secrets.randbelow(MAX_PING_ID) + 1, time.time()
                await websocket.send_text(json.dumps(Ping(id=number, server_time=sent).to_json()))
                while True:
                    text = await asyncio.wait_for(websocket.receive_text(), PING_TIMEOUT_S)
                    with contextlib.suppress(MessageError):
                        message = parse(text)
                        if isinstance(message, PongMessage) and message.id == number:
                            break
                samples.append(1e3 * (time.time() - sent))
        except (TimeoutError, WebSocketDisconnect):
            pass
        if len(samples) < PINGS // 2:
            with contextlib.suppress(RuntimeError):
                await websocket.close(1000, "too few pings answered: reload the page")
            return
        median = statistics.median(samples)
        await ask(db.record_event, participant, "round_trip",
                  {"median_ms": round(median, 3), "samples_ms": [round(s, 3) for s in samples]})  # fmt: skip
        await websocket.send_text(json.dumps(Measured(round_trip_ms=round(median, 3), samples=len(samples)).to_json()))
        with contextlib.suppress(RuntimeError):
            await websocket.close(1000)

    # -- the game -------------------------------------------------------------------------------------------------
    async def play_page(request: Request) -> Response:
        sid, seat = request.path_params["session"], request.path_params["seat"]
        split = split_session_id(sid)
        if split is None:
            return say(request, "No such page", "start from the recruitment link", status=404)
        participant, part = split
        found = await where(request, participant)
        if isinstance(found, Response):
            return found
        _, row, step = found
        if step is None or step.kind != "play" or step.part != part or seat != part_seat(study, row.order, part):
            return RedirectResponse(here(request, participant), status_code=303)
        return play_html(request, next_step=here(request, participant))

    async def channel(websocket: WebSocket) -> None:
        sid, seat = websocket.path_params["session"], websocket.path_params["seat"]
        await websocket.accept()
        split = split_session_id(sid)
        if split is None or not await ask(server.allowed, split[0], websocket.cookies.get(cookie_name(split[0]))):
            await close(websocket, CloseCode.UNKNOWN)
            return
        try:
            session = await ask(server.open, sid)
        except ServerFull:
            await close(websocket, CloseCode.FULL)
            return
        if session is None:  # not the participant's step now: the page goes to the one that is
            await close(websocket, CloseCode.NEXT)
            return
        if seat not in session.links:
            await close(websocket, CloseCode.UNKNOWN)
            return
        await serve_seat(websocket, session, seat)

    # -- the researcher -------------------------------------------------------------------------------------------
    def allowed(key: str | None) -> bool:
        return key is not None and secrets.compare_digest(key.encode(), dashboard_key.encode())

    async def dashboard(request: Request) -> Response:
        key = request.query_params.get("key")
        if not allowed(key):
            return say(request, "Refused", "the dashboard needs its key (printed when the study started)", 403)
        view = await ask(dashboard_view)
        close_action = f"{_root(request)}/dashboard/close{_query(request)}"
        return render(request, "dashboard.html", title="Dashboard", key=key, close_action=close_action, **view)

    def dashboard_view() -> dict[str, Any]:
        rows, scores, counted = db.participants(), db.scores(), db.counted()
        states = [*ACTIVE, *ENDED]
        between = study.assignment == "between"
        names = [c.name for c in study.conditions] if between else sorted({r.condition for r in rows})
        balance: dict[str, dict[str, Any]] = {n: {"counted": counted.get(n, 0), "states": {}, "score": "",
                                                  "success": ""} for n in names}  # fmt: skip
        participants = []
        for row in rows:
            entry = balance.setdefault(row.condition, {"counted": 0, "states": {}, "score": "", "success": ""})
            entry["states"][row.state] = entry["states"].get(row.state, 0) + 1
            played = scores.get(row.id)
            step = "complete" if row.completion_code else "" if row.state in ENDED else server.step_name(row)
            participants.append({"arrival": row.arrival, "id": row.id, "condition": row.condition,
                                 "state": row.state, "step": step, "trials": row.trial,
                                 "wanted": trials_wanted(study, row.order), "flags": list(row.flags),
                                 "reason": row.reason, "score": f"{played[1]:.1f}" if played else ""})  # fmt: skip
        for name, entry in balance.items():
            mine = [scores[r.id] for r in rows if r.condition == name and r.id in scores]
            trials = sum(n for n, _, _ in mine)
            if trials:
                entry["score"] = f"{sum(n * mean for n, mean, _ in mine) / trials:.1f}"
                entry["success"] = f"{sum(wins for _, _, wins in mine) / trials:.0%}"
        return {"is_open": db.is_open(), "counted": sum(counted.values()), "wanted": study.participants_wanted,
                "total": len(rows), "assignment": study.assignment, "states": states, "balance": balance,
                "participants": participants}  # fmt: skip

    async def close_study(request: Request) -> Response:
        form = await read_form(request)
        if form is None or not allowed(form.get("key", [None])[0]):
            return say(request, "Refused", "the dashboard needs its key", 403)
        await ask(db.close_study)
        key = quote(form["key"][0], safe="")
        query = _query(request)
        return RedirectResponse(f"{_root(request)}/dashboard{query}{'&' if query else '?'}key={key}", status_code=303)

    routes = [
        Route("/", enter),
        Route("/p/{participant}", step_page, methods=["GET", "POST"]),
        WebSocketRoute("/p/{participant}/screen", screen_channel),
        Route("/s/{session}/{seat}", play_page),
        WebSocketRoute("/ws/{session}/{seat}", channel),
        Route("/dashboard", dashboard),
        Route("/dashboard/close", close_study, methods=["POST"]),
        *static_routes(),
    ]
    hosts = hosts or AllowedHosts(frozenset(LOOPBACK_NAMES))
    return Gate(Starlette(routes=routes, lifespan=sweeping(server.put_away, server.close)), hosts=hosts, token=token)


def cookie_name(participant: str) -> str:
    """The cookie that holds the key of ``participant``'s browser (their id is in its name: a browser may hold
    several participants, as a researcher trying the study does)."""
    return f"coplay_{participant}"


async def read_form(request: Request) -> dict[str, list[str]] | None:
    """A URL-encoded form's fields (each name's values, in order), or None for one over ``FORM_MAX`` bytes."""
    body = b""
    async for chunk in request.stream():
        body += chunk
        if len(body) > FORM_MAX:
            return None
    form: dict[str, list[str]] = {}
    try:
        fields = parse_qsl(body.decode("utf-8", "replace"), keep_blank_values=True, max_num_fields=FIELDS_MAX)
    except ValueError:  # more fields than any study's form has
        return None
    for name, value in fields:
        form.setdefault(name, []).append(value)
    return form
