"""Frames per second of run_trials with two scripted partners and recording on, against bare env.step.

The reference replays, through env.reset and env.step alone, the very actions the scripted
session took (same start, same physics), so the difference is the cost of the
partners, the loop and the recorder, the trial file's write included. The two
alternate trial by trial in one process, which cancels the slow drifts of a
shared machine. Prints one JSON object.

    python benchmarks/play_loop.py [--trials 60] [--durable]
"""

from __future__ import annotations

import argparse
import json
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
from coplay.recording import Recorder  # noqa: E402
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=60)
    parser.add_argument("--durable", action="store_true", help="fsync every file (Recorder(durable=True))")
    args = parser.parse_args()
    core = pin_to_one_core()
    env, bare_env = coplay.parallel_env(), coplay.parallel_env()
    partners = {"tilt_x": ScriptedHuman("expert"), "tilt_y": ScriptedHuman("intermediate")}
    loop_s = bare_s = 0.0
    frames = 0
    with tempfile.TemporaryDirectory() as tmp:
        recorder = Recorder(Path(tmp) / "session", config=env.config, partners=partners, durable=args.durable)
        trials = iter_trials(env, partners, args.trials + 2, recorder=recorder, seed=0)
        for i in range(args.trials + 2):
            t0 = time.perf_counter()
            result = next(trials)  # plays one trial and writes its file
            elapsed = time.perf_counter() - t0
            replay = bare_replay(bare_env, recorder.directory / f"trial_{i:05d}.parquet", result.start_corner)
            if i >= 2:  # two warm-up trials: the first file written pays pyarrow's imports
                loop_s, bare_s, frames = loop_s + elapsed, bare_s + replay, frames + result.frames
    print(
        json.dumps(
            {
                "benchmark": "play_loop",
                "trials": args.trials,
                "frames": frames,
                "durable_fsync": args.durable,
                "run_trials_frames_per_s": round(frames / loop_s),
                "bare_env_step_frames_per_s": round(frames / bare_s),
                "loop_overhead_pct": round(100 * (loop_s / bare_s - 1), 1),
                "instrumented_breakdown": breakdown(args.trials, args.durable),
                "target": {"loop_overhead_pct": 25},
                "pinned_core": core,
                "machine": machine(),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
