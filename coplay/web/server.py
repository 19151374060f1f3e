"""The web app of ``coplay serve`` (Starlette; run under uvicorn) and how it is served.

Routes (under the root a proxy serves the app from, ``--root-path``):

- ``/``: a new session's id (nothing is made until a page connects: ``SessionHub``); one person is sent straight to
  their seat's page, a pair (``--seat both``) to a page with one link (and QR code) per seat;
- ``/s/{session}`` (the pair's page) and ``/s/{session}/{seat}`` (the game);
- ``/ws/{session}/{seat}``: the seat's live channel (``coplay.web.messages`` says what a page may send);
- ``/static/codes.js``: the channel's close codes, an ES module built from ``coplay.web.messages.CloseCode``;
- ``/static/...``: the page's files, from the package only.

Every request passes ``coplay.web.gate.Gate`` first: its Host, a WebSocket's Origin, the token (off loopback, or
behind a proxy: generated, printed and shown as a QR code) and the security headers of every answer.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import html
import ipaddress
import json
import logging
import secrets
import socket
import sys
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass
from importlib import resources
from typing import Any
from urllib.parse import quote

from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import HTMLResponse, PlainTextResponse, RedirectResponse, Response
from starlette.routing import BaseRoute, Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.types import ASGIApp
from starlette.websockets import WebSocket, WebSocketDisconnect

from coplay.web.gate import LOOPBACK_NAMES, AllowedHosts, Gate, csp
from coplay.web.messages import (
    CloseCode,
    ErrorFrame,
    IntentMessage,
    MessageError,
    Ping,
    PongMessage,
    ReadyMessage,
    ServerMessage,
    VisibilityMessage,
    close_codes_module,
    parse,
)
from coplay.web.rate_limit import RateLimit
from coplay.web.sessions import ServeOptions, ServerFull, SessionHub, WebSession

log = logging.getLogger("coplay.web")
# Intents: a page sends at most 100 a second; a burst of 200 is what a 2 s stall of the network or of this
# server's loop delivers at once.
MESSAGES_PER_S, BURST = 200.0, 200.0
MAX_REFUSED = 50  # refused messages before a connection is closed (CloseCode.POLICY)
LOG_LINES_PER_S, LOG_BURST = 0.2, 5.0  # log lines about one connection's refused messages
PING_INTERVAL = 1.0  # s: clock-offset pings
SWEEP_S = 5.0  # s: how often sessions that are done or idle are looked for and put away
SWITCH_INTERVAL = 5e-4  # s: how long a thread may hold the interpreter while another waits (Python's default 5 ms)
QUEUE_SIZE = 256  # messages waiting for a slow page; beyond it states are dropped, not queued
# The page's modules the server builds (from Python, the one source of what they hold) rather than reads from static/.
GENERATED = {"codes.js": close_codes_module}


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


async def close(websocket: WebSocket, code: CloseCode) -> None:
    """Close ``websocket`` with ``code`` and its reason (the page shows the reason)."""
    await websocket.close(int(code), code.reason)


def _query(request: Request | WebSocket) -> str:
    """The token as a query (percent-encoded: it goes into URLs, HTML attributes and play.html's import map)."""
    token = request.query_params.get("token")
    return f"?token={quote(token, safe='')}" if token else ""


def _root(request: Request) -> str:
    """Where the app is served from: ``""``, or the prefix a proxy serves it under (``--root-path``)."""
    return str(request.scope.get("root_path", "")).rstrip("/")


def _page(name: str) -> str:
    return (resources.files("coplay.web") / "static" / name).read_text()


def make_app(hub: SessionHub, *, token: str | None = None, hosts: AllowedHosts | None = None) -> ASGIApp:
    """The app serving ``hub``'s sessions: ``token`` required on every request when given, and only ``hosts``
    answered (default: the loopback names, on any port)."""
    seats = hub.options.humans
    hosts = hosts or AllowedHosts(frozenset(LOOPBACK_NAMES))

    async def new_session(request: Request) -> Response:
        sid = hub.mint()
        if sid is None:
            return PlainTextResponse(CloseCode.FULL.reason, status_code=503, headers={"retry-after": "60"})
        where = f"/s/{sid}" if len(seats) > 1 else f"/s/{sid}/{seats[0]}"
        return RedirectResponse(_root(request) + where + _query(request), status_code=303)

    def unknown(request: Request) -> bool:
        return not hub.known(request.path_params["session"])

    async def pair_page(request: Request) -> Response:
        if unknown(request):
            return PlainTextResponse("no such session (a resumed server needs --resume)", status_code=404)
        import segno

        sid, root = request.path_params["session"], _root(request)
        base = f"{request.url.scheme}://{request.url.netloc}"
        items = []
        for seat in seats:
            path = f"{root}/s/{sid}/{seat}{_query(request)}"
            qr = segno.make(base + path).svg_inline(scale=4)
            items.append(f'<li><a class="seat" href="{html.escape(path)}">{seat}</a><div>{qr}</div>'
                         f"<code>{html.escape(base + path)}</code></li>")  # fmt: skip
        body = _page("pair.html").replace("__SESSION__", sid).replace("__SEATS__", "\n".join(items))
        body = body.replace("__ROOT__", html.escape(root)).replace("__QUERY__", html.escape(_query(request)))
        return HTMLResponse(body)

    async def play_page(request: Request) -> Response:
        if unknown(request) or request.path_params["seat"] not in seats:
            return PlainTextResponse("no such session or seat (a resumed server needs --resume)", status_code=404)
        return play_html(request)

    async def channel(websocket: WebSocket) -> None:
        sid, seat = websocket.path_params["session"], websocket.path_params["seat"]
        await websocket.accept()
        try:
            session = hub.open(sid) if seat in seats else None
        except ServerFull:
            await close(websocket, CloseCode.FULL)
            return
        if session is None:
            await close(websocket, CloseCode.UNKNOWN)
            return
        await serve_seat(websocket, session, seat)

    routes = [
        Route("/", new_session),
        Route("/s/{session}", pair_page),
        Route("/s/{session}/{seat}", play_page),
        WebSocketRoute("/ws/{session}/{seat}", channel),
        *static_routes(),
    ]
    lifespan = sweeping(hub.put_away_idle, hub.close)  # sessions cut short at the end, recorded so
    app = Starlette(routes=routes, lifespan=lifespan)
    return Gate(app, hosts=hosts, token=token)


def static_routes() -> list[BaseRoute]:
    """The page's files: the modules the server builds (before static/'s files), then static/ from the package."""

    def generated(text: str) -> Callable[[Request], Awaitable[Response]]:
        async def module(request: Request) -> Response:
            return Response(text, media_type="text/javascript")

        return module

    return [*(Route(f"/static/{name}", generated(build())) for name, build in GENERATED.items()),
            Mount("/static", app=StaticFiles(packages=[("coplay.web", "static")]), name="static")]  # fmt: skip


def sweeping(put_away: Callable[[], object], close_all: Callable[[], None]) -> Callable[[Starlette], Any]:
    """An app's lifespan: ``put_away()`` every ``SWEEP_S`` while it serves, ``close_all()`` when it stops, both off
    the event loop (putting a session away joins its thread). A round that raises (a locked database, a session
    ending meanwhile) is logged and the next one tries again: the sweep never stops for good."""

    @contextlib.asynccontextmanager
    async def lifespan(app: Starlette) -> AsyncIterator[None]:
        loop = asyncio.get_running_loop()

        async def sweep() -> None:
            while True:
                await asyncio.sleep(SWEEP_S)
                try:
                    await loop.run_in_executor(None, put_away)
                except Exception:
                    log.exception("the sweep of idle sessions failed; it goes on")

        sweeper = asyncio.create_task(sweep())
        yield
        sweeper.cancel()
        await loop.run_in_executor(None, close_all)

    return lifespan


def play_html(request: Request, next_step: str = "") -> Response:
    """The game's page. ``next_step``: in an online study, where the page goes when its part is over."""
    # Every __QUERY__ and __ROOT__: the stylesheet's, the entry module's and each module's in the import map.
    nonce = secrets.token_urlsafe(16)
    body = _page("play.html").replace("__QUERY__", html.escape(_query(request)))
    body = body.replace("__ROOT__", html.escape(_root(request))).replace("__NONCE__", nonce)
    body = body.replace("__NEXT__", html.escape(next_step))
    return HTMLResponse(body, headers={"content-security-policy": csp(nonce)})


async def serve_seat(websocket: WebSocket, session: WebSession, seat: str) -> None:
    """One page's connection to one seat: what it says goes (checked) to the seat's link, what the session says
    goes to it. A page that connects to a seat another page holds takes it over; the other is closed
    (``CloseCode.REPLACED``)."""
    link = session.links[seat]
    loop = asyncio.get_running_loop()
    queue: asyncio.Queue[ServerMessage | CloseCode | None] = asyncio.Queue(QUEUE_SIZE)
    pings: dict[int, float] = {}

    def put(message: ServerMessage | CloseCode | None) -> None:
        # Replaced (None): nothing queued for this page matters any more. Closed by the application (a CloseCode):
        # what is queued goes first (a trial's status). Either way the close must get in.
        if message is None or (isinstance(message, CloseCode) and queue.full()):
            while not queue.empty():
                queue.get_nowait()
        elif queue.full():
            return  # a page that cannot keep up misses states; the game does not wait for it
        queue.put_nowait(message)

    def sender(message: ServerMessage | CloseCode | None) -> None:  # any thread
        with contextlib.suppress(RuntimeError):  # the loop has closed: the server is stopping
            loop.call_soon_threadsafe(put, message)

    previous = link.sender
    connection = link.attach(sender)
    if previous is not None:
        previous(None)  # tell the page that held the seat it was replaced
    session.poke()
    log.info("session %s %s: page connected", session.id, seat)

    async def write() -> None:
        for greeting in session.greet(seat):
            await websocket.send_text(json.dumps(greeting.to_json()))
        while True:
            message = await queue.get()
            if message is None or isinstance(message, CloseCode):
                await close(websocket, message or CloseCode.REPLACED)
                return
            await websocket.send_text(json.dumps(message.to_json()))

    async def ping() -> None:
        number = 0
        while True:
            number += 1
            pings[number] = time.time()
            pings.pop(number - 10, None)
            put(Ping(id=number, server_time=pings[number]))
            await asyncio.sleep(PING_INTERVAL)

    writer, pinger = asyncio.create_task(write()), asyncio.create_task(ping())
    limit, refused, last_error = RateLimit(MESSAGES_PER_S, BURST), 0, 0.0
    log_lines, logged = RateLimit(LOG_LINES_PER_S, LOG_BURST), 0
    try:
        while True:
            event = await websocket.receive()
            if event["type"] == "websocket.disconnect" or link.connection != connection:
                break  # gone, or replaced by another page: this one steers nothing from now on
            text = event.get("text")
            try:
                if text is None:
                    raise MessageError("bad_message", "messages are JSON text frames, not binary")
                message = parse(text)
            except MessageError as error:
                refused += 1
                if log_lines.allow():  # a page reconnecting with bad messages must not flood the log
                    more = f" ({refused - logged - 1} more refused since the last line)" if refused - logged > 1 else ""
                    log.warning("session %s %s: refused a message: %s%s", session.id, seat, error, more)
                    logged = refused
                if refused >= MAX_REFUSED:
                    await close(websocket, CloseCode.POLICY)
                    break
                if time.monotonic() - last_error > 0.2:  # an error frame per refusal, but never a flood of them
                    last_error = time.monotonic()
                    put(ErrorFrame(error=error.code, detail=error.detail))
                continue
            if isinstance(message, IntentMessage):
                if not limit.allow():
                    # Dropped, not refused: a burst after a stall is no misbehaviour worth closing a page over. Only
                    # intents are limited: a ready or a pong is never lost to a burst of them.
                    if time.monotonic() - last_error > 1.0:
                        last_error = time.monotonic()
                        detail = f"at most {MESSAGES_PER_S:g} intents a second"
                        put(ErrorFrame(error="too_frequent", detail=detail))
                    continue
                link.put_intent(message.angle, message.device, message.page_time)
            elif isinstance(message, ReadyMessage):
                link.put_ready()
                session.poke()
            elif isinstance(message, PongMessage) and message.id in pings:
                link.put_pong(pings.pop(message.id), message.page_time)
            elif isinstance(message, VisibilityMessage):
                session.page_visibility(seat, message.hidden)
    except WebSocketDisconnect:
        pass
    finally:
        link.detach(connection)
        session.poke()
        writer.cancel()
        pinger.cancel()
        log.info("session %s %s: page gone", session.id, seat)


def bind(host: str, port: int) -> socket.socket:
    """A listening socket on ``host``:``port`` (0: a free port): the URL can be printed before serving starts."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    sock.listen(128)
    sock.set_inheritable(True)
    return sock


@dataclass(frozen=True)
class Limits:
    """How much of this server one client may hold (uvicorn has no header timeout of its own)."""

    header_timeout_s: float = 10.0  # a connection that has not finished a request's headers by then is closed
    concurrency: int = 256  # connections and requests at once; beyond it uvicorn answers 503


def header_timeout_protocol(timeout_s: float) -> type[asyncio.Protocol]:
    """uvicorn's h11 protocol, closing a connection whose request headers are not complete ``timeout_s`` after it
    opened or after its last answer: without it a client that opens connections and never finishes a request
    (slowloris) holds every one of them for good."""
    import h11
    from uvicorn.protocols.http.h11_impl import H11Protocol

    class HeaderTimeout(H11Protocol):
        _header_timer: asyncio.TimerHandle | None = None

        def _arm(self) -> None:
            self._disarm()
            self._header_timer = self.loop.call_later(timeout_s, self._headers_late)

        def _disarm(self) -> None:
            if self._header_timer is not None:
                self._header_timer.cancel()
                self._header_timer = None

        def _headers_late(self) -> None:
            if self.conn.their_state is h11.IDLE and not self.transport.is_closing():
                self.transport.close()

        def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
            super().connection_made(transport)
            self._arm()

        def handle_events(self) -> None:
            super().handle_events()
            if self.conn.their_state is not h11.IDLE:  # the headers are in (a WebSocket's too: it has upgraded)
                self._disarm()

        def on_response_complete(self) -> None:
            super().on_response_complete()
            if not self.transport.is_closing() and self.conn.their_state is h11.IDLE:
                self._arm()  # the next request on this connection has as long

        def connection_lost(self, exc: Exception | None) -> None:
            self._disarm()
            super().connection_lost(exc)

    return HeaderTimeout


def quiet_websocket_protocol() -> type[asyncio.Protocol]:
    """uvicorn's WebSocket protocol (the ``websockets`` library's sans-I/O one), closing a text frame that is not
    UTF-8 with 1007 and one log line: uvicorn's own logs a traceback for it and then fails in its handler."""
    from uvicorn.protocols.websockets.websockets_sansio_impl import WebSocketsSansIOProtocol

    class QuietWebSocket(WebSocketsSansIOProtocol):
        def send_receive_event_to_app(self) -> None:
            if self.curr_msg_data_type == "text" and not self.close_sent:
                try:
                    b"".join(self.frames).decode()
                except UnicodeDecodeError:
                    self.frames = []
                    log.warning("closed a WebSocket that sent a text frame that is not UTF-8 (1007)")
                    self.conn.fail(1007, "invalid UTF-8")  # the close frame, and the protocol's state
                    self.handle_parser_exception()  # the app is told, the frame written, the transport closed
                    return
            super().send_receive_event_to_app()

    return QuietWebSocket


def server_config(
    app: ASGIApp,
    *,
    certfile: str | None = None,
    keyfile: str | None = None,
    root_path: str = "",
    forwarded_allow_ips: str | None = None,
    limits: Limits = Limits(),
) -> Any:
    """uvicorn's configuration of ``app``: WebSockets by the ``websockets`` library (``quiet_websocket_protocol``),
    the ``limits``, proxy headers (``X-Forwarded-For``/``-Proto``) believed from ``forwarded_allow_ips`` only
    (None: from nobody)."""
    import uvicorn

    return uvicorn.Config(app, http=header_timeout_protocol(limits.header_timeout_s), ws=quiet_websocket_protocol(),
                          ws_max_size=4096, ws_per_message_deflate=False, log_level="warning", lifespan="on",
                          ssl_certfile=certfile, ssl_keyfile=keyfile, timeout_graceful_shutdown=3, root_path=root_path,
                          proxy_headers=forwarded_allow_ips is not None, forwarded_allow_ips=forwarded_allow_ips,
                          limit_concurrency=limits.concurrency, server_header=False)  # fmt: skip


def serve(config: Any, sock: socket.socket, *, on_exit: Callable[[], None] | None = None) -> None:
    """Serve ``config`` (``server_config``) on ``sock`` until Ctrl-C or SIGTERM (``StoppingServer``)."""
    from coplay.web.stopping import StoppingServer

    StoppingServer(config, on_exit=on_exit).run(sockets=[sock])


def ready_for_frames(options: ServeOptions) -> None:
    """Make this process keep the sessions' frames on time: everything a first trial loads, loaded now; partners
    and torch frozen out of the garbage collector's full collections; a short interpreter switch interval."""
    from coplay.live.warm_up import warm_up

    plan = options.plan("000000")
    warm_up(options.config, agent_seat=plan.other_seat if plan.protocol else None)
    gc.collect()
    gc.freeze()  # no full collection over what is loaded now stalls a frame
    # A session's thread waking for its frame waits for the interpreter until the thread holding it yields, by
    # default after 5 ms (a late frame); the web server's loop and the other sessions yield far sooner this way.
    sys.setswitchinterval(SWITCH_INTERVAL)
