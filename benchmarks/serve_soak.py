"""A soak of ``coplay serve --workers``: bots play for a long while, with reloads, dropped connections and a killed
worker, and the server's memory is watched.

``--bots`` bots (persona P3 next to scripted:expert, ``--frames``-frame trials, sessions that never run out of
trials) play for ``--minutes``. Each bot reloads its page (closes its channel with 1001 and opens it again) and
drops its connection (no close frame) at random, on average every ``--chaos-s`` seconds each; at
``--kill-at-minute`` one worker is SIGKILLed and the front puts a new one in its place. The front's and every
worker's resident memory (RSS, from /proc) is sampled every ``--sample-s`` seconds.

At the end every session's recording is checked: each completed trial is recorded once (``run_trial`` 0, 1, ...
with no gap and no repeat), and each trial cut short (the kill) is marked so and played again. Prints one JSON
object: the counts, the frames' lateness, and the memory at minute 5 and at the end (the target: within 10%).

    python benchmarks/serve_soak.py [--minutes 30] [--bots 16] [--workers 2]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import re
import signal
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))
from _machine import machine  # noqa: E402
from _processes import descendants, rss_mb  # noqa: E402

from coplay.play.recording import load  # noqa: E402
from coplay.web.bots import Bot, run_bots  # noqa: E402
from coplay.web.sessions import LATE_FRAME_MS  # noqa: E402
from tests.browser import Server  # noqa: E402

WORKER = re.compile(r"worker (\d+) ready \(pid (\d+)\)")


def worker_pids(server: Server) -> dict[int, int]:
    """Each worker's pid, the latest for a worker that was replaced."""
    return {int(k): int(pid) for k, pid in WORKER.findall("".join(server.stderr))}


def check(out: Path) -> dict[str, object]:
    """Every session's recording: completed trials once each, cut trials marked and played again."""
    counts: Counter[str] = Counter()
    late, problems = [], []
    for recording in sorted(out.glob("*/recording")):
        trials = load(recording).trials
        counts["sessions"] += 1
        done = [t.entry["run_trial"] for t in trials if t.complete]
        if done != list(range(len(done))):
            problems.append(f"{recording.parent.name}: completed trials {done}")
        for trial in trials:
            late += [row["late_ms"] for row in trial.frame_timing()]
            if not trial.complete:
                counts["cut"] += 1
                again = [
                    t for t in trials if t.index > trial.index and t.entry["run_trial"] == trial.entry["run_trial"]
                ]
                if not again:
                    problems.append(f"{recording.parent.name}: trial {trial.index} cut short and not played again")
            else:
                counts["completed"] += 1
                reasons = trial.table.column("truncation_reason").to_pylist()
                counts["completed as disconnected"] += reasons[-1] == "disconnected"
    a = np.asarray(late) if late else np.full(1, np.nan)
    return {"trials": dict(counts), "problems": problems, "frames": len(late),
            "frame_lateness_ms": {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
                                  "max": float(a.max())},
            "late_frames": int(sum(ms > LATE_FRAME_MS for ms in late))}  # fmt: skip


async def soak(server: Server, args: argparse.Namespace) -> dict[str, object]:
    rng = random.Random(args.seed)
    seconds = 60.0 * args.minutes
    bots = [Bot(server.url, "P3", seed=k, duration=seconds, reconnect=True) for k in range(args.bots)]
    events: Counter[str] = Counter()
    samples: list[dict[str, object]] = []
    started = time.monotonic()

    async def chaos(bot: Bot) -> None:
        while time.monotonic() - started < seconds - 30:
            await asyncio.sleep(rng.expovariate(1.0 / args.chaos_s))
            if rng.random() < 0.5:
                await bot.reload()
                events["reloads"] += 1
            else:
                bot.drop()
                events["drops"] += 1

    async def kill() -> None:
        await asyncio.sleep(60.0 * args.kill_at_minute)
        victim = worker_pids(server)[args.workers - 1]
        os.kill(victim, signal.SIGKILL)
        events["workers_killed"] += 1
        print(f"serve_soak: killed worker {args.workers - 1} (pid {victim})", file=sys.stderr, flush=True)

    def sample() -> None:
        pids = descendants(server.process.pid)
        samples.append({"minute": (time.monotonic() - started) / 60, "rss_mb": sum(rss_mb(p) for p in pids),
                        "by_process_mb": {p: rss_mb(p) for p in pids}})  # fmt: skip

    async def sampling() -> None:
        while True:
            sample()
            await asyncio.sleep(args.sample_s)

    tasks = [asyncio.ensure_future(chaos(b)) for b in bots] + [asyncio.ensure_future(kill())]
    sampler = asyncio.ensure_future(sampling())
    reports = await run_bots(bots, stagger=0.25)
    for task in [*tasks, sampler]:
        task.cancel()
    sample()
    at_5 = min(samples, key=lambda s: abs(float(s["minute"]) - 5.0))  # type: ignore[arg-type]
    end = samples[-1]
    return {
        "events": dict(events),
        "bot_reconnects": sum(r.reconnects for r in reports),
        "bot_trials_heard": sum(len(r.trials) for r in reports),
        "bots_ended": dict(Counter(r.closed for r in reports)),
        "rss_mb_minute_5": at_5,
        "rss_mb_end": end,
        "rss_end_over_minute_5": float(end["rss_mb"]) / float(at_5["rss_mb"]),  # type: ignore[arg-type]
        "rss_mb_by_minute": [(round(float(s["minute"]), 2), round(float(s["rss_mb"]), 1)) for s in samples],  # type: ignore[arg-type]
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--bots", type=int, default=16)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--frames", type=int, default=50, help="frames per trial (default %(default)s: 10 s)")
    parser.add_argument("--chaos-s", type=float, default=240.0, help="mean time between one bot's reloads or drops")
    parser.add_argument("--kill-at-minute", type=float, default=15.0)
    parser.add_argument("--sample-s", type=float, default=15.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, help="keep the sessions here (default: a temporary folder)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        out = args.out or Path(scratch)
        serve_args = ["--workers", str(args.workers), "--partner", "scripted:expert", "--trials", "100000",
                      "--max-frames", str(args.frames), "--max-sessions", str(2 * args.bots)]  # fmt: skip
        with Server(out, *serve_args) as server:
            result = asyncio.run(soak(server, args))
        result["recordings"] = check(out)
    print(json.dumps({"benchmark": "serve_soak", "minutes": args.minutes, "bots": args.bots, "workers": args.workers,
                      "frames_per_trial": args.frames, "chaos_s": args.chaos_s, **result,
                      "targets": {"rss_end_over_minute_5_at_most": 1.10, "problems": 0},
                      "machine": machine()}, indent=1))  # fmt: skip


if __name__ == "__main__":
    main()
