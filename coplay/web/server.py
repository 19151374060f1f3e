"""The web app of ``coplay serve`` (Starlette; run under uvicorn) and how it is served.

Routes:

- ``/``: a new session; one person is sent straight to their seat's page, a pair (``--seat both``) to a page with
  one link (and QR code) per seat;
- ``/s/{session}`` (the pair's page) and ``/s/{session}/{seat}`` (the game);
- ``/ws/{session}/{seat}``: the seat's live channel (``coplay.web.messages`` says what a page may send);
- ``/static/codes.js``: the channel's close codes, an ES module built from ``coplay.web.messages.CloseCode``;
- ``/static/...``: the page's files, from the package only.

Bound to anything but loopback, every URL and WebSocket must carry ``?token=`` (generated, printed and shown as a
QR code); without it a request is refused (403) and a WebSocket closed with ``CloseCode.TOKEN``.
"""

from __future__ import annotations

import asyncio
import contextlib
import html
import ipaddress
import json
import logging
import secrets
import socket
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from importlib import resources
from typing import Any
from urllib.parse import parse_qs, quote

from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import HTMLResponse, PlainTextResponse, RedirectResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.types import ASGIApp, Receive, Scope, Send
from starlette.websockets import WebSocket, WebSocketDisconnect

from coplay.web.messages import (
    CloseCode,
    ErrorFrame,
    IntentMessage,
    MessageError,
    Ping,
    PongMessage,
    ReadyMessage,
    ServerMessage,
    close_codes_module,
    parse,
)
from coplay.web.rate_limit import RateLimit
from coplay.web.sessions import SessionHub, WebSession

log = logging.getLogger("coplay.web")
# Intents: a page sends at most 100 a second; a burst of 200 is what a 2 s stall of the network or of this
# server's loop delivers at once.
MESSAGES_PER_S, BURST = 200.0, 200.0
MAX_REFUSED = 50  # refused messages before a connection is closed (CloseCode.POLICY)
PING_INTERVAL = 1.0  # s: clock-offset pings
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


class TokenGate:
    """ASGI middleware: every HTTP request and WebSocket must carry ``?token=TOKEN`` (when a token is set)."""

    def __init__(self, app: ASGIApp, token: str | None) -> None:
        self.app, self.token = app, token

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if self.token is None or scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        given = parse_qs(scope.get("query_string", b"").decode("latin-1")).get("token", [""])[0]
        if secrets.compare_digest(given.encode(), self.token.encode()):
            await self.app(scope, receive, send)
            return
        log.warning("refused %s %s: no valid token", scope["type"], scope.get("path"))
        if scope["type"] == "websocket":
            await receive()  # the connect event
            await send({"type": "websocket.close", "code": int(CloseCode.TOKEN), "reason": CloseCode.TOKEN.reason})
            return
        response = PlainTextResponse("a valid ?token= is required (the one coplay serve printed)", status_code=403)
        await response(scope, receive, send)


async def close(websocket: WebSocket, code: CloseCode) -> None:
    """Close ``websocket`` with ``code`` and its reason (the page shows the reason)."""
    await websocket.close(int(code), code.reason)


def _query(request: Request | WebSocket) -> str:
    """The token as a query (percent-encoded: it goes into URLs, HTML attributes and play.html's import map)."""
    token = request.query_params.get("token")
    return f"?token={quote(token, safe='')}" if token else ""


def _page(name: str) -> str:
    return (resources.files("coplay.web") / "static" / name).read_text()


def make_app(hub: SessionHub, *, token: str | None = None) -> ASGIApp:
    """The app serving ``hub``'s sessions; ``token`` required on every request when given."""

    async def new_session(request: Request) -> Response:
        session = hub.new()
        if session is None:
            return PlainTextResponse("this server is full: try again when a session has ended", status_code=503)
        seats = list(session.plan.humans)
        where = f"/s/{session.id}" if len(seats) > 1 else f"/s/{session.id}/{seats[0]}"
        return RedirectResponse(where + _query(request), status_code=303)

    def find(request: Request | WebSocket) -> WebSession | None:
        return hub.get(request.path_params["session"])

    async def pair_page(request: Request) -> Response:
        session = find(request)
        if session is None:
            return PlainTextResponse("no such session (a resumed server needs --resume)", status_code=404)
        import segno

        base = f"{request.url.scheme}://{request.url.netloc}"
        items = []
        for seat in session.plan.humans:
            path = f"/s/{session.id}/{seat}{_query(request)}"
            qr = segno.make(base + path).svg_inline(scale=4)
            items.append(f'<li><a class="seat" href="{html.escape(path)}">{seat}</a><div>{qr}</div>'
                         f"<code>{html.escape(base + path)}</code></li>")  # fmt: skip
        body = _page("pair.html").replace("__SESSION__", session.id).replace("__SEATS__", "\n".join(items))
        return HTMLResponse(body)

    async def play_page(request: Request) -> Response:
        session = find(request)
        if session is None or request.path_params["seat"] not in session.links:
            return PlainTextResponse("no such session or seat (a resumed server needs --resume)", status_code=404)
        # Every __QUERY__: the stylesheet's, the entry module's and each module's in the import map.
        return HTMLResponse(_page("play.html").replace("__QUERY__", html.escape(_query(request))))

    async def channel(websocket: WebSocket) -> None:
        session = find(websocket)
        seat = websocket.path_params["seat"]
        await websocket.accept()
        if session is None or seat not in session.links:
            await close(websocket, CloseCode.UNKNOWN)
            return
        await serve_seat(websocket, session, seat)

    @contextlib.asynccontextmanager
    async def lifespan(app: Starlette) -> AsyncIterator[None]:
        yield
        await asyncio.get_running_loop().run_in_executor(None, hub.close)  # sessions cut short, recorded so

    def generated(text: str) -> Callable[[Request], Awaitable[Response]]:
        async def module(request: Request) -> Response:
            return Response(text, media_type="text/javascript")

        return module

    static = StaticFiles(packages=[("coplay.web", "static")])
    routes = [
        Route("/", new_session),
        Route("/s/{session}", pair_page),
        Route("/s/{session}/{seat}", play_page),
        WebSocketRoute("/ws/{session}/{seat}", channel),
        *(Route(f"/static/{name}", generated(build())) for name, build in GENERATED.items()),  # before static/'s files
        Mount("/static", app=static, name="static"),
    ]
    app = Starlette(routes=routes, lifespan=lifespan)
    return TokenGate(app, token)


async def serve_seat(websocket: WebSocket, session: WebSession, seat: str) -> None:
    """One page's connection to one seat: what it says goes (checked) to the seat's link, what the session says
    goes to it. A page that connects to a seat another page holds takes it over; the other is closed
    (``CloseCode.REPLACED``)."""
    link = session.links[seat]
    loop = asyncio.get_running_loop()
    queue: asyncio.Queue[ServerMessage | None] = asyncio.Queue(QUEUE_SIZE)
    pings: dict[int, float] = {}

    def put(message: ServerMessage | None) -> None:
        if message is None:  # replaced: nothing queued for this page matters any more, and the close must get in
            while not queue.empty():
                queue.get_nowait()
        elif queue.full():
            return  # a page that cannot keep up misses states; the game does not wait for it
        queue.put_nowait(message)

    def sender(message: ServerMessage | None) -> None:  # any thread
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
            if message is None:
                await close(websocket, CloseCode.REPLACED)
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
                log.warning("session %s %s: refused a message: %s", session.id, seat, error)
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


def serve(
    app: ASGIApp,
    sock: socket.socket,
    *,
    certfile: str | None = None,
    keyfile: str | None = None,
    on_exit: Callable[[], None] | None = None,
) -> None:
    """Serve ``app`` on ``sock`` until Ctrl-C or SIGTERM (uvicorn; WebSockets by the ``websockets`` library).

    ``on_exit()`` runs as soon as the signal arrives, before uvicorn closes any connection: the sessions must
    know they are stopping before their pages seem to go away, or a trial cut short would pass for a
    ``disconnected`` one that ended.
    """
    import uvicorn

    class Server(uvicorn.Server):
        def handle_exit(self, sig: int, frame: Any) -> None:
            if on_exit is not None:
                on_exit()
            super().handle_exit(sig, frame)

    config = uvicorn.Config(app, ws="websockets-sansio", ws_max_size=4096, log_level="warning", lifespan="on",
                            ssl_certfile=certfile, ssl_keyfile=keyfile, timeout_graceful_shutdown=3)  # fmt: skip
    Server(config).run(sockets=[sock])
