"""``coplay serve --workers N``: the sessions spread over N worker processes, behind one front that owns the port.

Python runs one thread at a time per process, so one process's sessions share one core. With workers, each
worker is a whole ``coplay serve`` app (``make_app``) with a hub of its own; the front does not speak HTTP. It
accepts each connection, reads (without taking) its request line, and hands the connection itself to a worker
(``socket.send_fds`` over a Unix socket). From then on the browser and that worker talk directly, so a seat's
frames cost no hop through the front. A connection goes

- to the worker that holds the session its path names (``/s/<id>``, ``/ws/<id>``), as the workers report
  (``opened``, ``away``);
- for an id a worker minted that no page has opened yet, to that worker: its ids are its index modulo N
  (``Slot``);
- a visit to ``/`` (a new session), to the worker with the fewest sessions in use: those it reported
  (``load``), and the visits sent to it that it had not yet counted when it reported;
- anything else (the static files), to the next worker in turn.

Workers answer every plain HTTP request with ``Connection: close``, so that each request is routed by the front
(a browser would otherwise send the next page's request down a connection to the last page's worker).

A worker that dies (killed, out of memory) loses its pages' connections; their trials in progress stay in their
journals (``coplay.play.trial_journal``). The front gives each of its sessions to another worker (``adopt``),
which records the cut trial as cut short, and starts a new worker in its place. The pages reconnect, as they do
after any dropped connection, and go on at the next trial.

TLS is the proxy's in front (docs/serve.md): the front must read the request line, so ``--tls`` needs one worker.
"""

from __future__ import annotations

import asyncio
import functools
import json
import logging
import math
import multiprocessing
import os
import re
import signal
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import uvicorn
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from coplay.web.gate import AllowedHosts
from coplay.web.server import make_app, ready_for_frames, server_config
from coplay.web.sessions import ServeOptions, SessionHub, Slot
from coplay.web.stopping import StoppingServer

log = logging.getLogger("coplay.web")
SESSION_IN_PATH = re.compile(rb"/(?:s|ws)/([0-9a-f]{12})(?:[/?# ]|$)")
REQUEST_LINE_MAX = 8192  # bytes: a longer request line is refused (the worker would answer it 414 anyway)
HEADER_TIMEOUT_S = 10.0  # a connection whose request line has not come by then is closed (as a worker's headers)
PENDING_MAX = 256  # connections waiting for their request line at once; more are closed
LOAD_EVERY_S = 0.5  # how often a worker reports its load, when it changed
STOP_WAIT_S = 15.0  # how long the front waits for a stopping worker before killing it
CONTROL_MAX = 4096  # bytes of one control message


@dataclass(frozen=True)
class WorkerSpec:
    """What every worker serves: the same app ``coplay serve`` makes in one process, for its share of sessions."""

    options: ServeOptions
    token: str | None
    hosts: AllowedHosts
    root_path: str = ""
    forwarded_allow_ips: str | None = None
    resume: tuple[str, ...] = field(default=())  # sessions this worker takes over as it starts


def share(options: ServeOptions, workers: int) -> ServeOptions:
    """A worker's share of ``--max-sessions`` (rounded up: the front sends new sessions to the least loaded)."""
    return replace(options, max_sessions=math.ceil(options.max_sessions / workers))


def _target(request_head: bytes) -> bytes:
    parts = request_head.split(b"\n", 1)[0].split(b" ")
    return parts[1] if len(parts) >= 2 else b""


def session_of(request_head: bytes) -> str | None:
    """The session id the request line's path names, if any."""
    match = SESSION_IN_PATH.search(_target(request_head) + b" ")
    return match.group(1).decode() if match else None


def is_visit(request_head: bytes, root_path: str = "") -> bool:
    """Whether the request is for ``/`` (under ``root_path``, which a proxy may have stripped): a new session."""
    path = _target(request_head).split(b"?", 1)[0]
    return path in (b"/", f"{root_path}/".encode(), root_path.encode() or b"/")


# -- a worker ---------------------------------------------------------------------------------------------------------


class CloseEachRequest:
    """ASGI middleware: every plain HTTP answer says ``Connection: close``, so each request reaches the front."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def closing(message: Message) -> None:
            if message["type"] == "http.response.start":
                message = {**message, "headers": [*message.get("headers", []), (b"connection", b"close")]}
            await send(message)

        await self.app(scope, receive, closing)


class HandedServer(StoppingServer):
    """A worker's uvicorn: no listening socket; it serves the connections the front hands it over ``inbox``, takes
    over the sessions the front names, and reports to the front over ``outbox``."""

    def __init__(self, config: uvicorn.Config, hub: SessionHub, inbox: socket.socket, outbox: Callable[..., None]):
        super().__init__(config, on_exit=hub.stopping)
        self.hub, self.inbox, self.report = hub, inbox, outbox

    async def startup(self, sockets: list[socket.socket] | None = None) -> None:
        await super().startup(sockets=[])
        config = self.config
        # uvicorn's own protocol factory (Server.startup's create_protocol), for connections made elsewhere.
        protocol: Any = config.http_protocol_class
        self._protocol = functools.partial(protocol, config=config, server_state=self.server_state,
                                           app_state=self.lifespan.state)  # fmt: skip
        loop = asyncio.get_running_loop()
        self.inbox.setblocking(False)
        loop.add_reader(self.inbox.fileno(), self._read_inbox)
        self._reporter = asyncio.create_task(self._report_load())
        self.report(op="ready", pid=os.getpid())

    def _read_inbox(self) -> None:
        while True:
            try:
                data, fds, _, _ = socket.recv_fds(self.inbox, CONTROL_MAX, 1)
            except BlockingIOError:
                return
            except OSError:
                data, fds = b"", []
            if not data:  # the front is gone: stop as at Ctrl-C (the sessions first)
                asyncio.get_running_loop().remove_reader(self.inbox.fileno())
                self.handle_exit(signal.SIGTERM, None)
                return
            message = json.loads(data)
            if message["op"] == "connection" and fds:
                connection = socket.socket(fileno=fds[0])
                asyncio.ensure_future(self._serve_connection(connection))
            elif message["op"] == "adopt":
                try:
                    self.hub.adopt(message["sid"])
                except Exception:  # a folder it cannot go on from: that session ends, the others go on
                    log.exception("cannot take over session %s", message["sid"])
            for extra in fds[1:]:
                os.close(extra)

    async def _serve_connection(self, connection: socket.socket) -> None:
        loop = asyncio.get_running_loop()
        try:
            await loop.connect_accepted_socket(self._protocol, sock=connection)
        except OSError:
            connection.close()

    async def _report_load(self) -> None:
        said = None
        while True:
            await asyncio.sleep(LOAD_EVERY_S)
            load = self.hub.load
            now = (load, self.hub.visits)
            if now != said:
                self.report(op="load", load=load, visits=self.hub.visits)
                said = now

    async def shutdown(self, sockets: list[socket.socket] | None = None) -> None:
        self._reporter.cancel()
        await super().shutdown(sockets)


def pin(slot: Slot) -> int | None:
    """Keep worker ``slot`` on one core of those this process may use (the ``slot.index``-th, in turn), where
    there are at least as many cores as workers; the core, or None. A worker's threads take turns on one
    interpreter lock: spread over several cores they hand it across cores, at a cost in time and lateness."""
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if len(cores) < slot.workers:
        return None
    core = cores[slot.index % len(cores)]
    os.sched_setaffinity(0, {core})
    return core


def worker_main(spec: WorkerSpec, slot: Slot, inbox: socket.socket, outbox: socket.socket) -> None:
    """A worker process: its hub, its sessions' frames kept on time, uvicorn serving what the front hands it."""
    os.setpgrp()  # a Ctrl-C in the terminal reaches the front only, which stops the workers in order
    pin(slot)
    logging.basicConfig(level=logging.WARNING, format=f"coplay serve worker {slot.index}: %(message)s")

    def report(**message: Any) -> None:
        try:
            outbox.send(json.dumps(message).encode())
        except OSError:
            pass  # the front is gone; the inbox's end stops this worker

    options = spec.options
    ready_for_frames(options)
    hub = SessionHub(options, slot=slot, on_change=lambda event, sid: report(op=event, sid=sid))
    for sid in spec.resume:
        hub.adopt(sid)
    app = CloseEachRequest(make_app(hub, token=spec.token, hosts=spec.hosts))
    config = server_config(app, root_path=spec.root_path, forwarded_allow_ips=spec.forwarded_allow_ips)
    try:
        HandedServer(config, hub, inbox, report).run()
    finally:
        hub.close()


# -- the front --------------------------------------------------------------------------------------------------------


@dataclass
class Worker:
    """The front's view of one worker process."""

    slot: Slot
    process: Any  # multiprocessing's Process
    inbox: socket.socket  # the front's end: connections and adoptions go down it
    outbox: socket.socket  # the front's end: the worker's reports come up it
    ready: bool = False
    load: int = 0  # sessions in use, as it last reported
    visits_counted: int = 0  # visits it had answered when it reported
    visits_sent: int = 0

    @property
    def busy(self) -> int:
        """Sessions in use, counting the visits on their way to it: each may become one."""
        return self.load + self.visits_sent - self.visits_counted


class Front:
    """The process that owns the port: it starts ``workers`` workers of ``spec``, hands each connection to the
    right one, and puts a dead worker's sessions on the others (and a new worker in its place)."""

    def __init__(self, spec: WorkerSpec, sock: socket.socket, workers: int, *, resume: list[str] | None = None,
                 on_ready: Callable[[], None] | None = None) -> None:  # fmt: skip
        self.spec, self.sock, self.count = replace(spec, options=share(spec.options, workers)), sock, workers
        self.on_ready = on_ready  # called once, when every worker first serves
        self.workers: dict[int, Worker] = {}
        self.owner: dict[str, int] = {}  # session id -> the slot whose worker holds it
        self.stopping = False
        self.pending = 0
        self._turn = 0
        self._context = multiprocessing.get_context("spawn")  # a clean interpreter: no torch state forked
        self._first = {k: tuple((resume or [])[k::workers]) for k in range(workers)}
        for k, sids in self._first.items():
            self.owner.update(dict.fromkeys(sids, k))
        self._stopped: asyncio.Event | None = None

    def run(self) -> None:
        asyncio.run(self._main())

    async def _main(self) -> None:
        loop = asyncio.get_running_loop()
        self._stopped = asyncio.Event()
        for signum in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(signum, self._stop)
        for k in range(self.count):
            self._start(k, self._first[k])
        self.sock.setblocking(False)
        accepting = asyncio.create_task(self._accept())
        await self._stopped.wait()
        accepting.cancel()
        await self._stop_workers()

    def _start(self, index: int, resume: tuple[str, ...] = ()) -> None:
        inbox, their_inbox = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        outbox, their_outbox = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        slot = Slot(index, self.count)
        args = (replace(self.spec, resume=resume), slot, their_inbox, their_outbox)
        process = self._context.Process(target=worker_main, name=f"coplay-serve-worker-{index}", args=args)
        process.start()
        their_inbox.close()
        their_outbox.close()
        worker = Worker(slot, process, inbox, outbox)
        self.workers[index] = worker
        loop = asyncio.get_running_loop()
        outbox.setblocking(False)
        loop.add_reader(outbox.fileno(), self._read_reports, worker)
        loop.add_reader(process.sentinel, self._ended, worker)
        print(f"coplay serve: worker {index} starting (pid {process.pid})", file=sys.stderr, flush=True)

    def _read_reports(self, worker: Worker) -> None:
        while True:
            try:
                data = worker.outbox.recv(CONTROL_MAX)
            except BlockingIOError:
                return
            except OSError:
                data = b""
            if not data:
                asyncio.get_running_loop().remove_reader(worker.outbox.fileno())
                worker.outbox.close()
                return
            message = json.loads(data)
            op = message["op"]
            if op == "ready":
                worker.ready = True
                print(f"coplay serve: worker {worker.slot.index} ready (pid {message['pid']})", file=sys.stderr,
                      flush=True)  # fmt: skip
                if (
                    self.on_ready is not None
                    and len(self.workers) == self.count
                    and all(w.ready for w in self.workers.values())
                ):
                    self.on_ready()
                    self.on_ready = None
            elif op == "load":
                worker.load, worker.visits_counted = int(message["load"]), int(message["visits"])
            elif op == "opened":
                self.owner[message["sid"]] = worker.slot.index
            elif op == "away" and self.owner.get(message["sid"]) == worker.slot.index:
                del self.owner[message["sid"]]

    def _ended(self, worker: Worker) -> None:
        loop = asyncio.get_running_loop()
        loop.remove_reader(worker.process.sentinel)
        worker.process.join()
        worker.inbox.close()
        if self.stopping or self.workers.get(worker.slot.index) is not worker:
            return
        code = worker.process.exitcode
        how = f"signal {-code}" if code is not None and code < 0 else f"exit code {code}"
        if not worker.ready:
            print(f"coplay serve: worker {worker.slot.index} failed to start ({how}); stopping", file=sys.stderr)
            self._stop()
            return
        orphans = [sid for sid, k in self.owner.items() if k == worker.slot.index]
        others = [w for w in self.workers.values() if w is not worker and w.ready]
        print(f"coplay serve: worker {worker.slot.index} ended ({how}); its {len(orphans)} session(s) go on "
              f"{'in the other workers' if others else 'in its replacement'}", file=sys.stderr, flush=True)  # fmt: skip
        del self.workers[worker.slot.index]
        kept: list[str] = []
        for sid in orphans:
            if not others:
                kept.append(sid)
                continue
            heir = min(others, key=lambda w: w.busy)
            if self._send(heir, {"op": "adopt", "sid": sid}):
                self.owner[sid] = heir.slot.index
                heir.load += 1  # until it reports: a page is coming back to it
            else:
                kept.append(sid)
        self._start(worker.slot.index, tuple(kept))

    def _send(self, worker: Worker, message: dict[str, Any], fd: int | None = None) -> bool:
        data = json.dumps(message).encode()
        try:
            if fd is None:
                worker.inbox.send(data)
            else:  # never wait on a worker that is not reading: the page's connection is dropped, and it retries
                socket.send_fds(worker.inbox, [data], [fd], socket.MSG_DONTWAIT)
        except OSError:
            return False
        return True

    async def _accept(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            connection, _ = await loop.sock_accept(self.sock)
            if self.pending >= PENDING_MAX:
                connection.close()
                continue
            asyncio.ensure_future(self._route(connection))

    async def _route(self, connection: socket.socket) -> None:
        self.pending += 1
        try:
            head = await self._request_line(connection)
            if head is not None:
                worker = self._worker_for(session_of(head), visit=is_visit(head, self.spec.root_path))
                if worker is None or not self._send(worker, {"op": "connection"}, connection.fileno()):
                    pass  # no worker to take it (one is starting): the page reconnects, a visit retries
        finally:
            self.pending -= 1
            connection.close()  # the worker has its own descriptor of it now

    async def _request_line(self, connection: socket.socket) -> bytes | None:
        """The connection's first bytes up to the end of its request line, left in place for the worker; None when
        it closes, sends too long a line or is too slow."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + HEADER_TIMEOUT_S
        while loop.time() < deadline:
            try:
                head = connection.recv(REQUEST_LINE_MAX, socket.MSG_PEEK)
            except BlockingIOError:
                head = None
            except OSError:
                return None
            if head == b"":
                return None
            if head is not None and b"\n" in head:
                return head
            if head is not None and len(head) >= REQUEST_LINE_MAX:
                return None
            if head is None:  # nothing yet: wait until there is
                ready = loop.create_future()
                loop.add_reader(connection.fileno(), _settle, ready)
                try:
                    await asyncio.wait_for(ready, deadline - loop.time())
                except TimeoutError:
                    return None
                finally:
                    loop.remove_reader(connection.fileno())
            else:  # part of a line: it stays readable, so look again a little later
                await asyncio.sleep(0.01)
        return None

    def _worker_for(self, sid: str | None, *, visit: bool) -> Worker | None:
        if sid is not None:
            index = self.owner.get(sid, Slot.of(sid, self.count))
            worker = self.workers.get(index)
            if worker is not None:
                return worker
        ready = [w for w in self.workers.values() if w.ready]
        if not ready:
            return None
        if not visit:
            self._turn += 1
            return ready[self._turn % len(ready)]
        chosen = min(ready, key=lambda w: w.busy)
        chosen.visits_sent += 1
        return chosen

    def _stop(self) -> None:
        if not self.stopping:
            self.stopping = True
            print("coplay serve: stopping the workers", file=sys.stderr, flush=True)
        if self._stopped is not None:
            self._stopped.set()

    async def _stop_workers(self) -> None:
        for worker in self.workers.values():
            if worker.process.is_alive():
                os.kill(worker.process.pid, signal.SIGTERM)
        deadline = time.monotonic() + STOP_WAIT_S
        for worker in self.workers.values():
            while worker.process.is_alive() and time.monotonic() < deadline:
                await asyncio.sleep(0.05)
            if worker.process.is_alive():
                worker.process.kill()
            worker.process.join()


def _settle(future: asyncio.Future[None]) -> None:
    """A reader's callback: it may run again before its awaiter wakes and removes it."""
    if not future.done():
        future.set_result(None)
