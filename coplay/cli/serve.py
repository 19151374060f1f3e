"""``coplay serve``: the maze in a web browser, a person in one seat (or two people), any partner in the other."""

from __future__ import annotations

import argparse
import gc
import re
import socket
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from coplay.cli.arguments import (
    add_preset_argument,
    add_seed,
    check_output_file,
    check_output_folder,
    count,
    integer,
    number,
)
from coplay.core.errors import ConfigError
from coplay.env import SEATS

PARTICIPANT = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


def add_parser(commands: Any) -> None:
    serve = commands.add_parser(
        "serve",
        help="play in a web browser: a person in a seat next to any partner, a learning agent or another person",
        description="Serve the maze as a web page (keyboard, mouse or touch, gamepad, a phone's tilt over --tls). "
        "Each visit to the printed URL is sent to a session of its own, made when its page connects: its folder "
        "is OUT/<session>.",
    )
    serve.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to listen on (default %(default)s; any other needs the printed token)",
    )
    serve.add_argument("--port", type=integer(0, 65_535), default=8000,
                       help="port (default %(default)s; 0 picks a free one)")  # fmt: skip
    serve.add_argument(
        "--seat",
        default="tilt_y",
        choices=[*SEATS, "both"],
        help="the person's seat (default %(default)s); both: two people, one link each",
    )
    serve.add_argument(
        "--partner", metavar="SPEC", help="the other seat's partner (see coplay play --help; default scripted:expert)"
    )
    serve.add_argument(
        "--protocol", metavar="NAME|FILE", help="an agent in the other seat learns by this protocol (co-learning, ...)"
    )
    serve.add_argument("--from", dest="agent", metavar="AGENT", help="the agent file the protocol starts from")
    serve.add_argument("--trials", type=count, default=10, help="trials a session plays (default %(default)s; "
                       "a protocol decides its own)")  # fmt: skip
    add_preset_argument(serve)
    serve.add_argument("--max-frames", type=integer(1, 100_000), metavar="N",
                       help="frames a trial may last (default the maze's 200: 40 s)")  # fmt: skip
    serve.add_argument(
        "--k-p",
        type=number(positive=True, high=100.0),
        metavar="K",
        help="the person's P-gain (default the maze's human_gain)",
    )
    serve.add_argument("--participant", default="browser", help="participant id for the recordings")
    add_seed(serve, help="seed of every session")
    serve.add_argument("--out", default="coplay-serve", help="the sessions' folder (default %(default)s)")
    serve.add_argument("--record", metavar="DIR", help="record each session into DIR/<session> (default "
                       "OUT/<session>/recording)")  # fmt: skip
    serve.add_argument("--resume", action="store_true", help="continue the unfinished sessions in --out")
    study = serve.add_argument_group("an online study (docs: online-study.md)")
    study.add_argument(
        "--study",
        metavar="STUDY.toml",
        help="serve this online study: its participants' whole path, "
        "the plans and pages its file names (the seat, partner and trial options do not apply)",
    )
    study.add_argument("--db", metavar="URL", help="the study's database (default sqlite under --out; "
                       "postgresql+psycopg://... for several processes)")  # fmt: skip
    serve.add_argument("--max-sessions", type=integer(1, 1024), default=16, help="sessions with a page connected "
                       "at once (default %(default)s; shared by --workers); a full server answers 503")  # fmt: skip
    serve.add_argument("--workers", type=integer(1, 64), default=1, help="processes the sessions are spread over, "
                       "one core each (default %(default)s); a killed one's sessions go on in the others")  # fmt: skip
    serve.add_argument("--tls", action="store_true", help="HTTPS (a phone's tilt needs it): --cert/--key, or a "
                       "self-signed certificate made in OUT/tls")  # fmt: skip
    serve.add_argument("--cert", metavar="FILE", help="TLS certificate (PEM), with --tls")
    serve.add_argument("--key", metavar="FILE", help="TLS private key (PEM), with --tls")
    proxy = serve.add_argument_group("behind a reverse proxy (docs: serve.md)")
    proxy.add_argument("--public-url", metavar="URL", help="the URL people open, at the proxy (https://lab.example."
                       "org/maze/): printed, in the QR codes, its host answered; a token is then required")  # fmt: skip
    proxy.add_argument("--root-path", default="", metavar="PREFIX", help="the path the proxy serves the app "
                       "under, which it strips (/maze); default: --public-url's path")  # fmt: skip
    proxy.add_argument(
        "--forwarded-allow-ips",
        metavar="IPS",
        help="the proxies whose X-Forwarded-For and "
        "X-Forwarded-Proto are believed (addresses or networks, comma-separated; default none)",
    )
    proxy.add_argument(
        "--allowed-host",
        action="append",
        default=[],
        metavar="NAME",
        help="another name this server answers to (repeatable; * for any, when the proxy checks)",
    )
    serve.set_defaults(run=run)


def _options(args: argparse.Namespace) -> Any:
    from coplay.core.config import preset
    from coplay.web.sessions import ServeOptions

    humans = tuple(SEATS) if args.seat == "both" else (args.seat,)
    if args.seat == "both" and (args.partner or args.protocol):
        raise ConfigError("--seat both puts people in both seats: there is no seat for --partner or --protocol")
    if args.partner and args.protocol:
        raise ConfigError("give --partner (a fixed partner) or --protocol (a learning agent), not both")
    if args.agent and not args.protocol:
        raise ConfigError("--from names the agent a --protocol starts from: give --protocol too")
    if not PARTICIPANT.match(args.participant):
        raise ConfigError(f"--participant must be 1 to 64 letters, digits, '.', '_' or '-', got {args.participant!r}")
    if (args.cert or args.key) and not (args.tls and args.cert and args.key):
        raise ConfigError("--cert and --key go together, with --tls")
    if args.tls and args.workers > 1:
        raise ConfigError("--workers hands each connection to a worker by its path, which TLS hides: serve "
                          "--workers behind a proxy that holds the certificate (docs/serve.md)")  # fmt: skip
    public_root(args)  # a bad --public-url or --root-path is refused before anything starts
    config = preset(args.preset) if args.max_frames is None else preset(args.preset, max_frames=args.max_frames)
    partner = None if args.seat == "both" or args.protocol else (args.partner or "scripted:expert")
    out = check_output_folder(args.out, "--out")
    record = check_output_folder(args.record, "--record") if args.record else None
    agent = None
    if args.agent:
        agent = Path(args.agent)
        if not agent.is_file():
            raise ConfigError(f"--from {agent}: no such agent file")
    return ServeOptions(humans=humans, config=config, out=out, participant=args.participant, partner=partner,
                        protocol=args.protocol, agent=None if agent is None else str(agent.resolve()),
                        trials=args.trials, seed=args.seed, record=record, max_sessions=args.max_sessions,
                        k_p=args.k_p)  # fmt: skip


def _check_plan(options: Any) -> None:
    """Make the plan's partner, protocol and agent once now, so a bad one is refused before serving."""
    from coplay.live import LivePlan

    plan: LivePlan = options.plan("000000")
    if plan.partner:
        from partners.registry import make_partner

        make_partner(plan.partner, options.config, seat=plan.other_seat or "")
    if plan.protocol:
        from trainers.launch import check_start
        from trainers.protocol import load_protocol

        # The agent may have learnt on trials of another length (--max-frames): its maze is not checked.
        check_start(load_protocol(plan.protocol), seat=plan.other_seat or "", start=plan.agent)


def run(args: argparse.Namespace) -> int:
    if args.study:
        from coplay.cli.serve_study import run_study

        return run_study(args)
    if args.db:
        raise ConfigError("--db is an online study's database: give --study too")
    from coplay.web.server import make_app, ready_for_frames, serve, server_config
    from coplay.web.sessions import SessionHub, resumable

    options = _options(args)
    _check_plan(options)
    listening = listen(args, options.out)
    sock, token, public_url, root_path = listening.sock, listening.token, listening.public_url, listening.root_path
    hub = None
    if args.workers == 1:
        ready_for_frames(options)
        hub = SessionHub(options, resume=args.resume)
        resumed = [sid for sid, s in hub.sessions.items() if not s.done]
    else:
        resumed = resumable(options) if args.resume else []
    url = listening.base + (f"?token={token}" if token else "")
    seats = "both seats (two people)" if args.seat == "both" else args.seat
    other = "" if args.seat == "both" else f", {options.protocol or options.partner} in the other seat"
    print(f"coplay serve: a person in {seats}{other}; sessions in {options.out}", file=sys.stderr)
    if public_url:
        print(f"coplay serve: listening on {listening.where}, behind the proxy at {public_url}", file=sys.stderr)
    if args.resume:
        print(f"coplay serve: resumed {len(resumed)} session(s): "
              + " ".join(f"{url.split('?')[0]}s/{sid}" for sid in resumed), file=sys.stderr)  # fmt: skip

    def announce() -> None:
        if token:
            import segno

            segno.make(url).terminal(out=sys.stderr, compact=True)
        print(f"coplay serve: open {url}", flush=True)

    hosts = listening.hosts
    if hub is None:
        from coplay.web.workers import Front, WorkerSpec

        spec = WorkerSpec(options, token, hosts, root_path=root_path, forwarded_allow_ips=args.forwarded_allow_ips)
        Front(spec, sock, args.workers, resume=resumed, on_ready=announce).run()  # the URL once the workers serve
        print("coplay serve: stopped (resume the unfinished sessions with --resume)", file=sys.stderr)
        return 0
    announce()
    try:
        config = server_config(make_app(hub, token=token, hosts=hosts), certfile=listening.certfile,
                               keyfile=listening.keyfile,
                               root_path=root_path, forwarded_allow_ips=args.forwarded_allow_ips)  # fmt: skip
        serve(config, sock, on_exit=hub.stopping)
    except KeyboardInterrupt:  # uvicorn has shut down and stopped the sessions; it raises the Ctrl-C it caught
        print("coplay serve: stopped (resume the unfinished sessions with --resume)", file=sys.stderr)
    finally:
        hub.close()
        gc.unfreeze()
    return 0


@dataclass(frozen=True)
class Listening:
    """Where ``coplay serve`` listens and how it is reached: its socket, token, TLS pair and public URL."""

    sock: socket.socket
    token: str | None  # every URL's, off loopback or behind a proxy
    certfile: str | None
    keyfile: str | None
    public_url: str | None
    root_path: str
    hosts: Any  # coplay.web.gate.AllowedHosts
    where: str  # host:port, as printed
    base: str  # the URL people open, without its token


def listen(args: argparse.Namespace, out: Path) -> Listening:
    """Bind ``--host``/``--port`` (``--tls``: with ``--cert``/``--key`` or a self-signed pair made in ``out/tls``)."""
    from coplay.web.gate import AllowedHosts
    from coplay.web.server import bind, is_loopback

    public_url, root_path = public_root(args)
    # Off loopback, or behind a proxy that puts it on the internet, every URL carries a token.
    token = None if is_loopback(args.host) and public_url is None else _token()
    certfile = keyfile = None
    if args.tls:
        from coplay.web.tls import check_pair, self_signed

        if args.cert:
            certfile, keyfile = str(check_existing(args.cert, "--cert")), str(check_existing(args.key, "--key"))
            check_pair(Path(certfile), Path(keyfile))
        else:
            cert, key = self_signed(out / "tls", [args.host])
            certfile, keyfile = str(cert), str(key)
    try:
        sock = bind(args.host, args.port)
    except OSError as error:
        raise ConfigError(f"cannot listen on {args.host}:{args.port}: {error.strerror or error}") from None
    port = sock.getsockname()[1]
    shown = socket.gethostname() if args.host in ("0.0.0.0", "::") else args.host
    shown = f"[{shown}]" if ":" in shown else shown
    base = public_url or f"{'https' if args.tls else 'http'}://{shown}:{port}{root_path}/"
    hosts = AllowedHosts.for_server(args.host, port, public_url=public_url, extra=args.allowed_host)
    return Listening(sock, token, certfile, keyfile, public_url, root_path, hosts, f"{shown}:{port}", base)


def public_root(args: argparse.Namespace) -> tuple[str | None, str]:
    """``--public-url`` (ending in /) and the root path: ``--root-path``, or the public URL's path."""
    from urllib.parse import urlsplit

    public = args.public_url
    if public is not None:
        parts = urlsplit(public)
        if parts.scheme not in ("http", "https") or not parts.hostname or parts.query or parts.fragment:
            raise ConfigError(f"--public-url must be http(s)://HOST[:PORT][/PATH], got {public!r}")
        public = public if public.endswith("/") else public + "/"
    root = args.root_path if args.root_path else (urlsplit(public).path if public else "")
    root = root.rstrip("/")
    if root and (not root.startswith("/") or not re.fullmatch(r"[A-Za-z0-9/_.~-]+", root) or "//" in root):
        raise ConfigError(f"--root-path must be a path such as /maze, got {args.root_path!r}")
    return public, root


TOKEN_VARIABLE = "COPLAY_TOKEN"  # several processes behind one proxy share one token, given in the environment


def _token() -> str:
    import os
    import secrets

    given = os.environ.get(TOKEN_VARIABLE)
    if given is None:
        return secrets.token_urlsafe(16)
    if len(given) < 16 or not re.fullmatch(r"[A-Za-z0-9_-]+", given):
        raise ConfigError(f"{TOKEN_VARIABLE} must be 16 or more letters, digits, '-' or '_' (a URL's token)")
    return given


def check_existing(path: str, argument: str) -> Path:
    checked = check_output_file(path, argument)  # a folder is refused by name
    if not checked.is_file():
        raise ConfigError(f"{argument} {path}: no such file")
    return checked
