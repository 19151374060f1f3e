"""``coplay serve --study STUDY.toml``: an online study's participants, each along their whole path, in browsers."""

from __future__ import annotations

import argparse
import gc
import os
import secrets
import sys
from typing import Any

from coplay.cli.arguments import check_output_folder
from coplay.core.errors import ConfigError, OutputExistsError

DASHBOARD_KEY_VARIABLE = "COPLAY_DASHBOARD_KEY"
# The options of a single plan that a study's file decides instead, with the value each has when not given.
PLAN_OPTIONS = {"seat": "tilt_y", "partner": None, "protocol": None, "agent": None, "trials": 10,
                "participant": "browser", "record": None, "max_frames": None, "preset": "paper", "seed": 0}  # fmt: skip


def run_study(args: argparse.Namespace) -> int:
    from coplay.online.database import DATABASE_FILE, StudyDatabase
    from coplay.online.study_file import Study
    from coplay.web.server import ready_for_frames, serve, server_config
    from coplay.web.study_app import make_study_app
    from coplay.web.study_server import StudyServer

    given = [f"--{name.replace('_', '-')}" for name, default in PLAN_OPTIONS.items()
             if getattr(args, name) != default]  # fmt: skip
    if given:
        raise ConfigError(f"--study: the study file says what each participant plays, so {', '.join(given)} "
                          "cannot be given with it")  # fmt: skip
    if args.workers > 1:
        raise ConfigError("--study is served by --workers 1: serve a study from several processes as several coplay "
                          "serve --study on one --db behind nginx (docs/online-study.md)")  # fmt: skip
    study = Study.load(args.study)
    options = study_options(study, args)
    check_partners(study, options)
    url = args.db or f"sqlite:///{(options.out / DATABASE_FILE).resolve()}"
    holds = (options.out / DATABASE_FILE).exists() if args.db is None else _holds(url, study.name)
    if holds and not args.resume:
        raise OutputExistsError(f"{args.db or options.out} already holds study {study.name!r}: continue it with "
                                "--resume, or choose another --out (or --db)")  # fmt: skip
    options.out.mkdir(parents=True, exist_ok=True)
    db = StudyDatabase(url, name=study.name, sha256=study.sha256, conditions=[c.name for c in study.conditions],
                       assignment=study.assignment, seed=study.seed,
                       time_limit_minutes=study.time_limit_minutes)  # fmt: skip
    from coplay.cli.serve import listen

    listening = listen(args, options.out)
    ready_for_frames(options)
    server = StudyServer(study, db, options)
    # Several processes serving one study (on one PostgreSQL) share one dashboard key, given in the environment.
    key = os.environ.get(DASHBOARD_KEY_VARIABLE) or secrets.token_urlsafe(16)
    if len(key) < 16:
        raise ConfigError(f"{DASHBOARD_KEY_VARIABLE} must be at least 16 characters, got {len(key)}")
    token = listening.token
    query = f"token={token}&" if token else ""
    ids = "&".join(f"{name}={{{name}}}" for name in study.id_parameters)
    print(f"coplay serve: study {study.name!r} ({study.assignment} subjects, {len(study.conditions)} conditions, "
          f"{study.participants_wanted} participants wanted; {len(db.participants())} arrived so far); data in "
          f"{options.out}, database {db.engine.url.render_as_string(hide_password=True)}", file=sys.stderr)  # fmt: skip
    if listening.public_url:
        print(f"coplay serve: listening on {listening.where}, behind the proxy at {listening.public_url}",
              file=sys.stderr)  # fmt: skip
    print(f"coplay serve: dashboard {listening.base}dashboard?{query}key={key}", file=sys.stderr, flush=True)
    print(f"coplay serve: open {listening.base}{'?token=' + token if token else ''}", flush=True)
    print(f"coplay serve: recruitment link {listening.base}?{query}{ids}", flush=True)
    app = make_study_app(server, token=token, hosts=listening.hosts, dashboard_key=key)
    try:
        config = server_config(app, certfile=listening.certfile, keyfile=listening.keyfile,
                               root_path=listening.root_path, forwarded_allow_ips=args.forwarded_allow_ips)  # fmt: skip
        serve(config, listening.sock, on_exit=server.stopping)
    except KeyboardInterrupt:
        print("coplay serve: stopped (continue the study with --resume)", file=sys.stderr)
    finally:
        server.close()
        gc.unfreeze()
    return 0


def _holds(url: str, name: str) -> bool:
    """Whether the database at ``url`` holds the study ``name`` already."""
    from sqlalchemy import create_engine, inspect, text

    engine = create_engine(url)
    try:
        if "studies" not in inspect(engine).get_table_names():
            return False
        with engine.connect() as connection:
            found = connection.execute(text("select 1 from studies where name = :name"), {"name": name}).first()
        return found is not None
    finally:
        engine.dispose()


def study_options(study: Any, args: argparse.Namespace) -> Any:
    """The ``ServeOptions`` every session of ``study`` is played under (its maze, its first condition's plan for
    warming up, the server's limits)."""
    from coplay.core.config import preset
    from coplay.web.sessions import ServeOptions

    config = preset(study.preset) if study.max_frames is None else preset(study.preset, max_frames=study.max_frames)
    first = study.conditions[0]
    return ServeOptions(humans=(first.seat,), config=config, out=check_output_folder(args.out, "--out"),
                        partner=first.partner, protocol=first.protocol,
                        agent=None if first.agent is None else str(first.agent), max_sessions=args.max_sessions,
                        k_p=args.k_p)  # fmt: skip


def check_partners(study: Any, options: Any) -> None:
    """Make every condition's partner (and the practice's) once, and check each protocol's agent, so a bad one is
    refused before anyone is let in."""
    from partners.registry import make_partner

    other = {"tilt_x": "tilt_y", "tilt_y": "tilt_x"}
    for condition in study.conditions:
        if condition.partner:
            make_partner(condition.partner, options.config, seat=other[condition.seat])
        else:
            from trainers.launch import check_start
            from trainers.protocol import load_protocol

            start = None if condition.agent is None else str(condition.agent)
            check_start(load_protocol(condition.protocol), seat=other[condition.seat], start=start)
    if study.practice_trials:
        make_partner(study.practice_partner, options.config, seat=other[study.conditions[0].seat])
