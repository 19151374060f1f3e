"""The browser seat's latency and capacity: whole trials played through a real headless Chromium on loopback.

Two parts. Latency: one person's page plays ``--latency-trials`` trials, nothing pinned. Capacity: for each number
of concurrent sessions K, one `coplay serve` pinned to core 0 (taskset) serves K pages of one headless Chromium,
which this process pins to the other core, so that the pages do not take the server's core. Each page presses
Space and holds the arrow keys in turn through each trial next to scripted:expert; the figures come from the
sessions' recordings:

- input to apply, beyond the frame quantisation (ms): for each frame whose intent was new, the page-to-server time
  of that intent (its arrival less the page's timestamp, the page's clock corrected by the measured offset) plus
  how late the frame's commands reached the tray after the frame's nominal start (the frame's ``latency_ms``). The
  wait for the next 200 ms frame boundary is the quantisation, left out;
- frame lateness (ms): how late each frame ended after its deadline (``late_ms``); a frame more than
  ``LATE_FRAME_MS`` late counts as late;
- capacity: the largest K whose sessions had no late frame.

In the capacity runs the pages share one core, so their page-to-server times grow with K: that is the test
browser's core, not the server. The bots' capacity (``coplay bots``, no browser) is measured the same way for each
``--bot-workers`` count: one worker pinned to core 0, or several workers, each pinned to a core of its own by
``coplay serve``; the bots run in a process of their own on the last core, niced, since they stand in for people
on devices of their own. The reference is K = 1 in the same command: each K's frame-lateness p99 is also given
as a ratio to it. Prints one JSON object.

    python benchmarks/browser_latency.py [--sessions 1,2,4,8,12,16] [--frames 50] [--screenshot FILE]
    python benchmarks/browser_latency.py --bots-only --bot-sessions 16,32,48,64,96,128 --bot-workers 1,2
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))
from _machine import machine  # noqa: E402
from _processes import cpu_s, descendants  # noqa: E402

from coplay.play.recording import load  # noqa: E402
from coplay.web.sessions import LATE_FRAME_MS  # noqa: E402
from tests.browser import CHROMIUM_ARGS, Server, chromium_path, wait_phase  # noqa: E402

KEYS = ("ArrowRight", "ArrowLeft")
BOTS_NICE = 10  # the bots stand in for people on devices of their own: they yield the server's core to it
HOLD_S = 0.6


def play(chromium, url: str, sessions: int, trials: int, screenshot: Path | None) -> None:
    """Open ``sessions`` pages; in each, ``trials`` times: Space, then the keys held in turn until the trial ends."""
    pages = []
    for number in range(sessions):
        # The pages share one core here (a person has a device of their own): all but the first drawn small.
        size = {"width": 900, "height": 700} if number == 0 else {"width": 360, "height": 280}
        page = chromium.new_page(viewport=size)
        page.goto(url)
        pages.append(page)
    shot = screenshot is None
    for _ in range(trials):
        for page in pages:
            wait_phase(page, "waiting", timeout=90)
        for page in pages:
            page.keyboard.press("Space")
        for page in pages:  # a slow browser may find a page's short trial over already
            wait_phase(page, "playing", "waiting", "done", timeout=90)
        turn = 0
        while any(page.evaluate("window.coplay.phase") == "playing" for page in pages):
            key = KEYS[turn % len(KEYS)]
            for page in pages:
                page.keyboard.down(key)
            time.sleep(HOLD_S)
            for page in pages:
                page.keyboard.up(key)
            if not shot and turn == 2:
                pages[0].screenshot(path=str(screenshot))
                shot = True
            turn += 1
    for page in pages:
        wait_phase(page, "done", timeout=60)
        page.close()


def measure(playwright, sessions: int, trials: int, frames: int, cpu: int | None, screenshot: Path | None) -> dict:
    """One server, ``sessions`` pages of one browser, ``trials`` trials each: the figures of their recordings."""
    chromium = playwright.chromium.launch(executable_path=chromium_path(), args=CHROMIUM_ARGS)
    try:
        with tempfile.TemporaryDirectory() as scratch:
            out = Path(scratch)
            with Server(out, "--partner", "scripted:expert", "--trials", str(trials), "--max-frames", str(frames),
                        "--max-sessions", str(max(sessions, 1)), cpu=cpu) as server:  # fmt: skip
                play(chromium, server.url, sessions, trials, screenshot)
            return {"sessions": sessions, "trials_each": trials, **figures(out)}
    finally:
        chromium.close()


def measure_bots(sessions: int, frames: int, cpu: int | None, workers: int = 1) -> dict:
    """One server of ``workers`` worker(s), ``sessions`` bots (``coplay bots``, persona P3, one trial each) in a
    process of their own, niced (``BOTS_NICE``) so that they take what the server leaves of the core they share."""
    with tempfile.TemporaryDirectory() as scratch:
        out = Path(scratch)
        with Server(out, "--partner", "scripted:expert", "--trials", "1", "--max-frames", str(frames),
                    "--max-sessions", str(max(sessions, 1)), "--workers", str(workers), cpu=cpu) as server:  # fmt: skip
            pids = descendants(server.process.pid)
            cpu_before = sum(cpu_s(pid) for pid in pids)
            children_before = resource.getrusage(resource.RUSAGE_CHILDREN)
            started = time.monotonic()
            command = [sys.executable, "-m", "coplay.cli", "bots", server.url, "--n", str(sessions), "--persona", "P3",
                       "--trials", "1"]  # fmt: skip
            bots = subprocess.run(
                command, capture_output=True, text=True, check=True, preexec_fn=lambda: os.nice(BOTS_NICE)
            )
            wall = time.monotonic() - started
            server_cpu = sum(cpu_s(pid) for pid in pids) - cpu_before
            children = resource.getrusage(resource.RUSAGE_CHILDREN)
            bots_cpu = sum(getattr(children, f) - getattr(children_before, f) for f in ("ru_utime", "ru_stime"))
        ended = json.loads(bots.stdout)["ended"]
        return {"sessions": sessions, "workers": workers, "server_core": cpu, "wall_s": wall, "bots_ended": ended,
                "server_cores_used": server_cpu / wall, "bots_cores_used": bots_cpu / wall, **figures(out)}  # fmt: skip


def figures(out: Path) -> dict[str, object]:
    beyond, transit, start, late = [], [], [], []
    frames = 0
    for recording in sorted(out.glob("*/recording")):
        for trial in load(recording).trials:
            timing = {row["frame"]: row for row in trial.frame_timing()}
            frames += len(timing)
            late += [row["late_ms"] for row in timing.values()]
            for row in trial.frame_inputs("tilt_y"):
                if row["held"] or row["event_time"] is None:
                    continue
                wire = 1e3 * (row["arrival"] - row["event_time"])
                transit.append(wire)
                start.append(timing[row["frame"]]["latency_ms"])
                beyond.append(wire + timing[row["frame"]]["latency_ms"])

    def spread(values: list[float]) -> dict[str, float]:
        a = np.asarray(values) if values else np.full(1, np.nan)
        return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}

    return {
        "frames": frames,
        "inputs": len(beyond),
        "input_to_apply_beyond_quantisation_ms": spread(beyond),
        "page_to_server_ms": spread(transit),
        "frame_start_ms": spread(start),
        "frame_lateness_ms": spread(late),
        "late_frames": int(sum(ms > LATE_FRAME_MS for ms in late)),
    }


def with_ratios(runs: list[dict]) -> None:
    """Each run's frame-lateness p99 as a ratio to the first run's (the fewest sessions, same command)."""
    for row in runs:
        row[f"frame_lateness_p99_ratio_to_{runs[0]['sessions']}_session"] = (
            row["frame_lateness_ms"]["p99"] / runs[0]["frame_lateness_ms"]["p99"]
        )


def most_without_late_frames(runs: list[dict]) -> int:
    """The most sessions that, and every smaller count tried, had no late frame."""
    held = 0
    for row in runs:
        if row["late_frames"]:
            break
        held = row["sessions"]
    return held


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sessions", default="1,2,4,8,12,16", help="numbers of concurrent sessions to try")
    parser.add_argument("--frames", type=int, default=50, help="frames per trial (default %(default)s: 10 s)")
    parser.add_argument("--latency-trials", type=int, default=4, help="trials of the latency run (default %(default)s)")
    parser.add_argument("--screenshot", type=Path, help="save a screenshot of the page mid-trial")
    parser.add_argument("--bot-sessions", default="1,8,16,32,48,64", help="numbers of concurrent bot sessions to try")
    parser.add_argument("--bots-only", action="store_true", help="only the bots' capacity (no browser)")
    parser.add_argument("--bot-workers", default="1", help="coplay serve --workers counts for the bots' capacity: "
                        "one worker is pinned to one core, more share every core with the bots")  # fmt: skip
    args = parser.parse_args()
    counts = [int(k) for k in args.sessions.split(",")]
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    server_cpu = cores[0] if len(cores) >= 2 and shutil.which("taskset") else None
    latency, capacity, held = None, [], None
    if not args.bots_only:
        from playwright.sync_api import sync_playwright

        with sync_playwright() as playwright:
            # Latency: one person, nothing pinned (the server and the browser share the machine as they would).
            print("browser_latency: latency, 1 session", file=sys.stderr, flush=True)
            latency = measure(playwright, 1, args.latency_trials, args.frames, None, args.screenshot)
    # Capacity: the server alone on one core; this process, Playwright's driver and the browser (started anew, so
    # that they inherit it), or the bots, on the other.
    if server_cpu is not None:
        os.sched_setaffinity(0, set(cores[1:]))
    if not args.bots_only:
        from playwright.sync_api import sync_playwright

        with sync_playwright() as playwright:
            for k in counts:
                print(f"browser_latency: capacity, {k} session(s)", file=sys.stderr, flush=True)
                capacity.append(measure(playwright, k, 1, args.frames, server_cpu, None))
        with_ratios(capacity)
        held = most_without_late_frames(capacity)
    bots, by_workers = [], {}
    for workers in [int(w) for w in args.bot_workers.split(",")]:
        runs = []
        for k in [int(k) for k in args.bot_sessions.split(",")]:
            print(f"browser_latency: bots' capacity, {k} session(s), {workers} worker(s)", file=sys.stderr, flush=True)
            runs.append(measure_bots(k, args.frames, server_cpu if workers == 1 else None, workers))
        with_ratios(runs)
        bots += runs
        by_workers[workers] = most_without_late_frames(runs)
    print(json.dumps({
        "benchmark": "browser_latency",
        "late_frame_ms": LATE_FRAME_MS,
        "frames_per_trial": args.frames,
        "latency": latency,
        "capacity": {"server_core": server_cpu, "runs": capacity, "sessions_without_late_frames": held},
        "bot_capacity": {"server_core": server_cpu, "bots_cores": sorted(os.sched_getaffinity(0)), "persona": "P3",
                         "runs": bots, "sessions_without_late_frames_by_workers": by_workers},
        "targets": {"input_to_apply_beyond_quantisation_p99_ms": 20, "frame_lateness_p99_ms": 5,
                    "sessions_on_one_core_without_late_frames": 8,
                    "bot_sessions_with_lateness_p99_under_5_ms_and_max_under_20_ms": 48},
        "reference": "each capacity run against the first of its kind (fewest sessions), same command",
        "machine": machine(),
    }, indent=1))  # fmt: skip


if __name__ == "__main__":
    main()
