"""Control frames per second of MazeEnv.step against a bare mujoco.mj_step loop.

Both run the same model through the same physics in the same process: first an
untimed pass of the env records the rate commands its limits let through and
the start states; then, in alternating rounds, the env replays its random
actions (timed) and the bare loop replays those commands with
``mj_step(model, data, nstep=steps_per_frame)`` (timed). Prints one JSON object.

    python benchmarks/env_step.py [--frames 20000] [--rounds 5] [--preset paper]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine, pin_to_one_core  # noqa: E402

import coplay  # noqa: E402


def record(env: coplay.MazeEnv, actions: np.ndarray) -> tuple[np.ndarray, dict[int, np.ndarray]]:
    """The commands the env applied each frame, and the MuJoCo state at each reset."""
    tray = env.tray
    ctrl, starts = np.zeros((len(actions), 2)), {}
    for i, (ax, ay) in enumerate(actions):
        if not env.agents:
            env.reset()
            starts[i] = np.concatenate([tray.data.qpos, tray.data.qvel])
        _, _, _, _, info = env.step({"tilt_x": ax, "tilt_y": ay})
        ctrl[i] = info["tilt_x"]["applied_rate_tilt_x"], info["tilt_x"]["applied_rate_tilt_y"]
    return ctrl, starts


def time_env(env: coplay.MazeEnv, actions: np.ndarray) -> float:
    env.reset(options={"start_corner": 0})
    step, reset = env.step, env.reset
    t0 = time.perf_counter()
    for ax, ay in actions:
        if not env.agents:
            reset()
        step({"tilt_x": ax, "tilt_y": ay})
    return len(actions) / (time.perf_counter() - t0)


def time_bare(model: mujoco.MjModel, ctrl: np.ndarray, starts: dict[int, np.ndarray], nstep: int) -> float:
    data = mujoco.MjData(model)
    nq = model.nq
    ctrl_list = ctrl.tolist()
    t0 = time.perf_counter()
    for i, (ut, up) in enumerate(ctrl_list):
        start = starts.get(i)
        if start is not None:
            mujoco.mj_resetData(model, data)
            data.qpos[:], data.qvel[:] = start[:nq], start[nq:]
            mujoco.mj_forward(model, data)
        data.ctrl[0], data.ctrl[1] = ut, up
        mujoco.mj_step(model, data, nstep=nstep)
    return len(ctrl_list) / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20000)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    core = pin_to_one_core()

    env = coplay.parallel_env(preset=args.preset)
    if env.config.actuation_delay:
        # The bare loop replays one command per frame; a delay splits frames in two.
        parser.error(f"preset {args.preset!r} has an actuation delay, which the bare loop cannot replay")
    rng = np.random.default_rng(args.seed)
    actions = [tuple(pair) for pair in rng.uniform(-1, 1, size=(args.frames, 2, 1)).astype(np.float32)]
    env.reset(options={"start_corner": 0})
    starts0 = np.concatenate([env.tray.data.qpos, env.tray.data.qvel])
    ctrl, starts = record(env, actions)
    starts[0] = starts0
    nstep = env.config.steps_per_frame

    env_fps, bare_fps = [], []
    for _ in range(args.rounds):
        env_fps.append(time_env(env, actions))
        bare_fps.append(time_bare(env.tray.model, ctrl, starts, nstep))
    env_median, bare_median = statistics.median(env_fps), statistics.median(bare_fps)
    ratios = [e / b for e, b in zip(env_fps, bare_fps, strict=True)]
    print(
        json.dumps(
            {
                "benchmark": "env_step",
                "preset": args.preset,
                "frames_per_round": args.frames,
                "rounds": args.rounds,
                "timestep_s": env.config.timestep,
                "physics_steps_per_frame": nstep,
                "env_frames_per_s": round(env_median),
                "bare_mj_step_frames_per_s": round(bare_median),
                "env_over_bare": round(statistics.median(ratios), 4),
                "env_overhead_pct": round(100 * (1 / statistics.median(ratios) - 1), 2),
                "real_time_factor": round(env_median * env.config.frame_duration, 1),
                "per_round": {"env": [round(v) for v in env_fps], "bare": [round(v) for v in bare_fps]},
                "targets": {"env_frames_per_s": 5000, "env_overhead_pct": 10},
                "pinned_core": core,
                "machine": machine(),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
