"""Frames per second of run_trials with two scripted partners and recording on, against bare env.step.

The reference replays, through env.reset and env.step alone, the very actions the scripted
session took (same start, same physics), so the difference is the cost of the
partners, the loop and the recorder, the trial file's write included. The two
alternate trial by trial in one process, which cancels the slow drifts of a
shared machine; the overhead is the median over rounds of trials. Prints one JSON object.

    python benchmarks/play_loop.py [--rounds 7] [--trials 20] [--durable]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine, pin_to_one_core  # noqa: E402

import coplay  # noqa: E402
from coplay.play import iter_trials  # noqa: E402
from coplay.play.recording import Recorder, trial_file  # noqa: E402
from partners import ScriptedHuman  # noqa: E402


def bare_replay(env: coplay.MazeEnv, path: Path, corner: int) -> float:
    """Seconds for env.reset and env.step alone over the actions recorded in one trial file."""
    table = pq.read_table(path)
    actions = np.stack([table.column(f"action_{seat}").to_numpy() for seat in coplay.SEATS], 1)[:, :, None]
    t0 = time.perf_counter()
    env.reset(options={"start_corner": corner})
    for ax, ay in actions:
        env.step({"tilt_x": ax, "tilt_y": ay})
    return time.perf_counter() - t0


def breakdown(trials: int, durable: bool) -> dict[str, float]:
    """A separate, instrumented run: where the loop's own time goes, in microseconds a frame."""
    env = coplay.parallel_env()
    partners = {"tilt_x": ScriptedHuman("expert"), "tilt_y": ScriptedHuman("intermediate")}
    spent = {"partners_act": 0.0, "trial_file_write": 0.0}

    def timed(function, key):
        def wrapper(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                spent[key] += time.perf_counter() - t0

        return wrapper

    for partner in partners.values():
        partner.act = timed(partner.act, "partners_act")
    with tempfile.TemporaryDirectory() as tmp:
        recorder = Recorder(Path(tmp) / "session", config=env.config, partners=partners, durable=durable)
        recorder.end_trial = timed(recorder.end_trial, "trial_file_write")
        frames = sum(r.frames for r in iter_trials(env, partners, trials, recorder=recorder, seed=0))
    per_trial = 1e3 * spent["trial_file_write"] / trials
    return {
        **{f"{key}_us_per_frame": round(1e6 * value / frames, 1) for key, value in spent.items()},
        "trial_file_write_ms_per_trial": round(per_trial, 2),
        "mean_frames_per_trial": round(frames / trials, 1),
    }


def overheads(rounds: int, trials: int, durable: bool) -> tuple[list[float], int, float, float]:
    """The loop's overhead over bare env.step in each round of ``trials`` trials, and the totals.

    Each trial is played by run_trials, then its recorded actions are replayed bare; a
    round's overhead is the ratio of its two sums. The median over rounds shrugs off a
    round that a burst of load on the shared machine happened to hit.
    """
    env, bare_env = coplay.parallel_env(), coplay.parallel_env()
    partners = {"tilt_x": ScriptedHuman("expert"), "tilt_y": ScriptedHuman("intermediate")}
    per_round: list[float] = []
    loop_total = bare_total = 0.0
    frames = 0
    with tempfile.TemporaryDirectory() as tmp:
        recorder = Recorder(Path(tmp) / "session", config=env.config, partners=partners, durable=durable)
        played = iter_trials(env, partners, rounds * trials + 2, recorder=recorder, seed=0)
        for i in range(2):  # warm-up: the first file written pays pyarrow's imports
            result = next(played)
            bare_replay(bare_env, recorder.directory / trial_file(i), result.start_corner)
        for r in range(rounds):
            loop_s = bare_s = 0.0
            for i in range(2 + r * trials, 2 + (r + 1) * trials):
                t0 = time.perf_counter()
                result = next(played)  # plays one trial and writes its file
                loop_s += time.perf_counter() - t0
                bare_s += bare_replay(bare_env, recorder.directory / trial_file(i), result.start_corner)
                frames += result.frames
            per_round.append(100 * (loop_s / bare_s - 1))
            loop_total, bare_total = loop_total + loop_s, bare_total + bare_s
    return per_round, frames, loop_total, bare_total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--trials", type=int, default=20, help="trials a round")
    parser.add_argument("--durable", action="store_true", help="fsync every file (Recorder(durable=True))")
    args = parser.parse_args()
    core = pin_to_one_core()
    per_round, frames, loop_s, bare_s = overheads(args.rounds, args.trials, args.durable)
    print(
        json.dumps(
            {
                "benchmark": "play_loop",
                "rounds": args.rounds,
                "trials_per_round": args.trials,
                "frames": frames,
                "durable_fsync": args.durable,
                "run_trials_frames_per_s": round(frames / loop_s),
                "bare_env_step_frames_per_s": round(frames / bare_s),
                "loop_overhead_pct": round(statistics.median(per_round), 1),
                "loop_overhead_pct_per_round": [round(x, 1) for x in per_round],
                "loop_overhead_pct_pooled": round(100 * (loop_s / bare_s - 1), 1),
                "instrumented_breakdown": breakdown(args.rounds * args.trials, args.durable),
                "target": {"loop_overhead_pct": 25},
                "pinned_core": core,
                "machine": machine(),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
