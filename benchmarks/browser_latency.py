"""The browser seat's latency and capacity: whole trials played through a real headless Chromium on loopback.

For each number of concurrent sessions K, one `coplay serve` (pinned to core 0 with taskset) serves K pages of one
headless Chromium (this process and the browser pinned to the other core, so that the pages do not take the
server's core). Each page presses Space and holds the arrow keys in turn through a trial next to scripted:expert;
the figures come from the sessions' recordings:

- input to apply, beyond the frame quantisation (ms): for each frame whose intent was new, the page-to-server time
  of that intent (its arrival less the page's timestamp, the page's clock corrected by the measured offset) plus
  how late the frame's commands reached the tray after the frame's nominal start (the frame's ``latency_ms``). The
  wait for the next 200 ms frame boundary is the quantisation, left out;
- frame lateness (ms): how late each frame ended after its deadline (``late_ms``); a frame more than
  ``LATE_FRAME_MS`` late counts as late;
- capacity: the largest K whose sessions had no late frame.

The reference is K = 1 in the same command: each K's p99s are also given as ratios to it. Prints one JSON object.

    python benchmarks/browser_latency.py [--sessions 1,2,4,8,12,16] [--frames 50] [--screenshot FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))
from _machine import machine  # noqa: E402

from coplay.recording import load  # noqa: E402
from coplay.web.sessions import LATE_FRAME_MS  # noqa: E402
from tests.browser import CHROMIUM_ARGS, Server, chromium_path, wait_phase  # noqa: E402

KEYS = ("ArrowRight", "ArrowLeft")
HOLD_S = 0.6


def play(chromium, url: str, sessions: int, screenshot: Path | None) -> None:
    """Open ``sessions`` pages, start a trial in each, hold keys in turn until every trial is over."""
    pages = []
    for _ in range(sessions):
        page = chromium.new_page(viewport={"width": 900, "height": 700})
        page.goto(url)
        pages.append(page)
    for page in pages:
        wait_phase(page, "waiting")
    for page in pages:
        page.keyboard.press("Space")
    for page in pages:
        wait_phase(page, "playing", timeout=30)
    turn, shot = 0, screenshot is None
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
        wait_phase(page, "done", "waiting", timeout=30)
        page.close()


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sessions", default="1,2,4,8,12,16", help="numbers of concurrent sessions to try")
    parser.add_argument("--frames", type=int, default=50, help="frames per trial (default %(default)s: 10 s)")
    parser.add_argument("--screenshot", type=Path, help="save a screenshot of the first page mid-trial")
    args = parser.parse_args()
    counts = [int(k) for k in args.sessions.split(",")]
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    server_cpu = cores[0] if len(cores) >= 2 and shutil.which("taskset") else None
    if server_cpu is not None:
        os.sched_setaffinity(0, set(cores[1:]))  # this process and the browser it starts: off the server's core
    from playwright.sync_api import sync_playwright

    results = []
    with sync_playwright() as playwright:
        chromium = playwright.chromium.launch(executable_path=chromium_path(), args=CHROMIUM_ARGS)
        for k in counts:
            with tempfile.TemporaryDirectory() as scratch:
                out = Path(scratch)
                with Server(out, "--partner", "scripted:expert", "--trials", "1", "--max-frames", str(args.frames),
                            "--max-sessions", str(max(counts)), cpu=server_cpu) as server:  # fmt: skip
                    play(chromium, server.url, k, args.screenshot if k == counts[0] else None)
                results.append({"sessions": k, **figures(out)})
        chromium.close()
    reference = results[0]
    for row in results:
        for name in ("input_to_apply_beyond_quantisation_ms", "frame_lateness_ms"):
            row[f"{name}_p99_ratio_to_{reference['sessions']}_session"] = row[name]["p99"] / reference[name]["p99"]
    clean = [row["sessions"] for row in results if row["late_frames"] == 0]
    print(json.dumps({
        "benchmark": "browser_latency",
        "server_core": server_cpu,
        "late_frame_ms": LATE_FRAME_MS,
        "frames_per_trial": args.frames,
        "results": results,
        "sessions_without_late_frames": max(clean) if clean else 0,
        "targets": {"input_to_apply_beyond_quantisation_p99_ms": 20, "frame_lateness_p99_ms": 5,
                    "sessions_on_one_core_without_late_frames": 8},
        "reference": f"{reference['sessions']} session(s), same command",
        "machine": machine(),
    }, indent=1))  # fmt: skip


if __name__ == "__main__":
    main()
