"""``coplay bots``: synthetic participants for a running ``coplay serve``, each a scripted persona on its own
connection (``coplay.web.bots``)."""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from typing import Any

from coplay.cli.arguments import add_preset_argument, add_seed, count, integer, number
from coplay.core.errors import ConfigError


def add_parser(commands: Any) -> None:
    bots = commands.add_parser(
        "bots",
        help="synthetic participants for a running coplay serve: scripted personas speaking the page's protocol",
        description="Start N bots at URL (the one coplay serve printed, token and all). Each opens a session of "
        "its own, presses ready and steers every trial as the persona would; a line per trial, then one JSON "
        "summary on stdout.",
    )
    bots.add_argument("url", help="the server's URL, as coplay serve printed it")
    bots.add_argument("--n", type=integer(1, 1000), default=1, help="bots at once (default %(default)s)")
    bots.add_argument("--persona", default="expert", help="the persona each bot plays (default %(default)s)")
    bots.add_argument("--trials", type=count, help="trials each bot plays (default: until its session is done)")
    bots.add_argument("--duration", type=number(positive=True, high=86_400.0), metavar="S",
                      help="stop after S seconds")  # fmt: skip
    add_preset_argument(bots)
    add_seed(bots, help="seed of the bots' personas (bot k plays seed + k)")
    bots.add_argument("--insecure", action="store_true", help="accept a certificate no one vouches for "
                      "(coplay serve --tls's self-signed one)")  # fmt: skip
    bots.add_argument("--reconnect", action="store_true", help="open a channel that dropped again, as the page "
                      "does (a server's worker that died, a network that went away)")  # fmt: skip
    bots.add_argument("--study", metavar="STUDY.toml", help="a coplay serve --study: each bot walks a participant's "
                      "whole path (entry check, consent, practice, blocks, questionnaires, completion); personas "
                      "P1 to P7 in turn")  # fmt: skip
    bots.set_defaults(run=run)


def run_study_bots(args: argparse.Namespace) -> int:
    import asyncio

    from coplay.online.study_file import Study
    from coplay.web.study_bots import StudyBot
    from coplay.web.study_bots import run_study_bots as run_all

    if args.insecure or args.trials or args.duration:
        raise ConfigError("--study: each bot plays the study's path to its end, over HTTP: --insecure, --trials and "
                          "--duration do not apply")  # fmt: skip
    study = Study.load(args.study)
    bots = [StudyBot(args.url, study, f"bot-{args.seed + k:04d}", persona=f"P{1 + (args.seed + k) % 7}",
                     seed=args.seed + k) for k in range(args.n)]  # fmt: skip
    reports = asyncio.run(run_all(bots))
    for report in reports:
        print(f"coplay bots: {report.participant}: {len(report.trials)} trials, {report.ended}"
              + (f", code {report.code}" if report.code else ""), file=sys.stderr)  # fmt: skip
    summary = {"bots": len(reports), "study": study.name, "ended": dict(Counter(r.ended for r in reports)),
               "trials": sum(len(r.trials) for r in reports)}  # fmt: skip
    print(json.dumps(summary))
    return 0


def run(args: argparse.Namespace) -> int:
    import asyncio
    import ssl

    if args.study:
        return run_study_bots(args)

    from coplay.web.bots import Bot, BotReport, run_bots

    context = None
    if args.insecure:
        context = ssl.create_default_context()
        context.check_hostname, context.verify_mode = False, ssl.CERT_NONE

    def heard(report: BotReport, status: dict[str, Any]) -> None:
        print(f"coplay bots: session {report.session}: {status['line']}", file=sys.stderr, flush=True)

    bots = [Bot(args.url, args.persona, trials=args.trials, duration=args.duration, seed=args.seed + k,
                maze=args.preset, context=context, on_trial=heard, reconnect=args.reconnect)
            for k in range(args.n)]  # fmt: skip
    reports = asyncio.run(run_bots(bots))
    trials = [t for r in reports for t in r.trials]
    summary = {
        "bots": len(reports),
        "persona": args.persona,
        "trials": len(trials),
        "successes": sum(bool(t["success"]) for t in trials),
        "mean_score": sum(t["score"] for t in trials) / len(trials) if trials else None,
        "late_frames": sum(t["late_frames"] for t in trials),
        "reconnects": sum(r.reconnects for r in reports),
        "ended": dict(sorted(Counter(r.closed for r in reports).items())),
    }
    print(json.dumps(summary))
    return 0
