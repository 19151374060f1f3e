"""What stands between the open internet and ``coplay serve``'s app: an ASGI middleware, checked in this order.

1. **Host.** A request whose ``Host`` is not one of the server's own names is refused (HTTP 400, a WebSocket
   closed with ``CloseCode.HOST``): a page on a foreign site whose name was made to resolve here (DNS rebinding)
   reaches nothing. ``AllowedHosts`` says which names are the server's, as Jupyter's server does.
2. **Origin.** A WebSocket whose ``Origin`` is not the page's own host is closed with ``CloseCode.ORIGIN``: a
   browser sends its page's origin with every WebSocket, so a foreign page cannot steer a seat. A client that is
   no browser (``coplay bots``) sends none and is let through, as Jupyter's server does.
3. **Token.** Where a token is set, every request and WebSocket carries exactly one ``?token=`` and it is the
   token (compared in constant time); otherwise HTTP 403, or a WebSocket accepted and closed with
   ``CloseCode.TOKEN`` so that the page can say why (a handshake refused with 403 reaches a page as 1006).
4. **Headers.** Every HTTP response gets ``SECURITY_HEADERS``, and a ``Content-Security-Policy`` unless the app
   set one of its own (a page with an inline script sets one naming its nonce, ``csp()``).
"""

from __future__ import annotations

import logging
import secrets
import socket
from collections.abc import Iterable
from dataclasses import dataclass
from urllib.parse import parse_qs, urlsplit

from starlette.datastructures import Headers, MutableHeaders
from starlette.responses import PlainTextResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from coplay.web.messages import CloseCode

log = logging.getLogger("coplay.web")
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")
SECURITY_HEADERS = {
    "x-content-type-options": "nosniff",
    "x-frame-options": "DENY",  # frame-ancestors 'none' for browsers that predate it
    "referrer-policy": "no-referrer",  # the token in a URL never leaves as a Referer
    "cache-control": "no-store",  # pages and files fetched with a token stay out of caches
}


def csp(nonce: str | None = None, *, forms: bool = False) -> str:
    """The page's Content-Security-Policy: its own files only; ``nonce`` lets one inline script in (the import map);
    ``forms``: its forms may be sent, to this server only (an online study's pages).

    ``connect-src 'self'`` covers the page's own ``ws:``/``wss:`` (CSP level 3); ``data:`` images are the empty
    favicon.
    """
    script = f"'self' 'nonce-{nonce}'" if nonce else "'self'"
    form = "'self'" if forms else "'none'"
    return (f"default-src 'self'; script-src {script}; style-src 'self'; img-src 'self' data:; connect-src 'self'; "
            f"frame-ancestors 'none'; base-uri 'none'; form-action {form}")  # fmt: skip


def split_host(host: str) -> tuple[str, int | None]:
    """``name:port``, ``[v6]:port``, ``name`` as (lower-case name without brackets, port or None); ValueError if
    it is none of these."""
    parts = urlsplit(f"//{host}")
    name, port = parts.hostname, parts.port  # .port raises ValueError for a port that is not a number
    if not name or parts.path or parts.query or parts.fragment or parts.username is not None:
        raise ValueError(f"not a host: {host!r}")
    return name.lower(), port


@dataclass(frozen=True)
class AllowedHosts:
    """The names a request's ``Host`` may carry: ``names`` on ``port`` (None: any port), and ``anywhere`` on any.

    ``*`` among ``anywhere`` lets every name in: the operator's choice for a server behind a proxy that checks.
    """

    names: frozenset[str]
    port: int | None = None
    anywhere: frozenset[str] = frozenset()

    @classmethod
    def for_server(cls, host: str, port: int, *, public_url: str | None = None,
                   extra: Iterable[str] = ()) -> AllowedHosts:  # fmt: skip
        """The names of a server bound to ``host``:``port``: loopback's, the bound address, this machine's names
        when bound to every address, ``public_url``'s host (behind a proxy, on the proxy's port), and ``extra``."""
        names = set(LOOPBACK_NAMES)
        if host in ("0.0.0.0", "::"):
            names |= machine_names()
        else:
            names.add(host.lower().strip("[]"))
        anywhere = {name.lower().strip("[]") for name in extra}
        if public_url:
            anywhere.add(split_host(urlsplit(public_url).netloc)[0])
        return cls(frozenset(names), port, frozenset(anywhere))

    def allows(self, host: str | None) -> bool:
        if not host:
            return False
        try:
            name, port = split_host(host)
        except ValueError:
            return False
        if "*" in self.anywhere or name in self.anywhere:
            return True
        return name in self.names and (self.port is None or port in (None, self.port))


def machine_names() -> set[str]:
    """This machine's host name, its fully qualified name and the addresses they resolve to."""
    names = {socket.gethostname().lower(), socket.getfqdn().lower()}
    for name in list(names):
        try:
            names |= {str(info[4][0]).lower() for info in socket.getaddrinfo(name, None)}
        except OSError:  # a name that does not resolve: it is still the name a person may type
            pass
    return names


class Gate:
    """The ASGI middleware above: ``hosts`` allowed, ``token`` required when given."""

    def __init__(self, app: ASGIApp, *, hosts: AllowedHosts, token: str | None = None) -> None:
        self.app, self.hosts, self.token = app, hosts, token

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = Headers(scope=scope)
        refusal = self._refusal(scope, headers)
        if refusal is None:
            await self.app(scope, receive, self._with_headers(send) if scope["type"] == "http" else send)
        elif scope["type"] == "websocket":
            code, _ = refusal
            await receive()  # the connect event; accepted, so that the close and its code reach the page
            await send({"type": "websocket.accept"})
            await send({"type": "websocket.close", "code": int(code), "reason": code.reason})
        else:
            code, text = refusal
            status = 403 if code is CloseCode.TOKEN else 400
            await PlainTextResponse(text, status_code=status)(scope, receive, self._with_headers(send))

    def _refusal(self, scope: Scope, headers: Headers) -> tuple[CloseCode, str] | None:
        """Why the request is refused (its close code and what an HTTP answer says), or None."""
        what = f"{scope['type']} {scope.get('path')}"
        if not self.hosts.allows(headers.get("host")):
            log.warning("refused %s: Host %r is not this server's", what, headers.get("host"))
            return CloseCode.HOST, "this server does not answer to that Host name"
        origin = headers.get("origin")
        if scope["type"] == "websocket" and origin is not None and not same_host(origin, headers.get("host", "")):
            log.warning("refused %s: Origin %r is not this server's", what, origin)
            return CloseCode.ORIGIN, ""
        if self.token is not None:
            given = parse_qs(scope.get("query_string", b"").decode("latin-1")).get("token", [])
            # One value only: with two, which one counts would depend on who reads the query.
            if len(given) != 1 or not secrets.compare_digest(given[0].encode(), self.token.encode()):
                log.warning("refused %s: no valid token", what)
                return CloseCode.TOKEN, "a valid ?token= is required (the one coplay serve printed)"
        return None

    def _with_headers(self, send: Send) -> Send:
        async def sending(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = MutableHeaders(scope=message)
                for name, value in SECURITY_HEADERS.items():
                    headers[name] = value
                if "content-security-policy" not in headers:
                    headers["content-security-policy"] = csp()
            await send(message)

        return sending


def same_host(origin: str, host: str) -> bool:
    """Whether ``origin`` (``scheme://host[:port]``) names the host of ``host`` (a Host header), port and all."""
    parts = urlsplit(origin)
    if parts.scheme not in ("http", "https") or not parts.netloc:
        return False  # "null" (a sandboxed frame, a file) included
    try:
        name, port = split_host(parts.netloc)
        host_name, host_port = split_host(host)
    except ValueError:
        return False
    default = 443 if parts.scheme == "https" else 80
    return name == host_name and (port or default) == (host_port or default)
