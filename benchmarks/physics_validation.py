"""The physics checks behind the default timestep and solver settings, as JSON.

For each candidate timestep: rolling acceleration on held tilts against the
closed form (both balls), wall tunnelling of shots at the walls, and frames
per second of the bare model; plus the fastest ball that bang-bang play
produces at the default settings, which sets how fast a shot the walls must stop.

    python benchmarks/physics_validation.py
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine, pin_to_one_core  # noqa: E402

import coplay  # noqa: E402
from coplay.core.config import MazeConfig  # noqa: E402
from coplay.physics import MujocoTray  # noqa: E402
from coplay.physics.mjcf import ball_inertia  # noqa: E402

G = 9.81
SHOTS = [((-0.16, 0.0), (1, -1)), ((0.12, -0.05), (-1, 1)), ((0.1, 0.0), (1, 0)), ((-0.1, 0.15), (0, 1))]


def closed_form(config: MazeConfig, tilt: float) -> float:
    r, roll = config.ball_radius, config.friction[2]
    k = ball_inertia(config) / (config.ball_mass * r**2)
    return G * (math.sin(tilt) - roll * math.cos(tilt) / r) / (1 + k)


def rolling(config: MazeConfig, tilt: float) -> float:
    tray = MujocoTray(config)
    tray.reset(np.array([-0.12, 0.12, 0, 0, 0, tilt, 0, 0]))
    v = [tray.apply(0.0, 0.0).state[2] for _ in range(3)]
    return (v[2] - v[0]) / (2 * config.frame_duration)


def tunnelled(config: MazeConfig, speed: float) -> tuple[int, int]:
    tray, through, shots = MujocoTray(config), 0, 0
    for (x0, y0), direction in SHOTS:
        d = np.array(direction, float) / np.hypot(*direction)
        for offset in np.linspace(0, speed * config.timestep, 6, endpoint=False):
            x, y = np.array([x0, y0]) - offset * d
            # Faster than any start the env allows: this is the margin being measured.
            tray.reset(np.array([x, y, speed * d[0], speed * d[1], 0, 0, 0, 0]), check=False)
            for _ in range(3):
                s = tray.apply(0.0, 0.0).state
            crossed = (s[1] < s[0]) if direction == (1, -1) else (s[1] > s[0]) if direction == (-1, 1) else False
            through += crossed or max(abs(s[0]), abs(s[1])) > config.half_size
            shots += 1
    return through, shots


def frames_per_second(config: MazeConfig, frames: int = 3000) -> float:
    tray = MujocoTray(config)
    rng = np.random.default_rng(0)
    commands = rng.uniform(-1, 1, size=(frames, 2)).tolist()
    t0 = time.perf_counter()
    for i, (ut, up) in enumerate(commands):
        if i % 200 == 0:
            tray.reset(np.array([*config.starts[(i // 200) % 3], 0, 0, 0, 0, 0, 0]))
        tray.apply(ut, up)
    return frames / (time.perf_counter() - t0)


def fastest_ball(trials: int = 30) -> float:
    env = coplay.parallel_env()
    rng = np.random.default_rng(1)
    fastest = 0.0
    for _ in range(trials):
        obs, _ = env.reset()
        held = np.ones((2, 1), np.float32)
        while env.agents:
            if rng.random() < 0.3:
                held = rng.choice([-1.0, 1.0], size=(2, 1)).astype(np.float32)
            obs, *_ = env.step({"tilt_x": held[0], "tilt_y": held[1]})
            fastest = max(fastest, float(np.hypot(obs["tilt_x"][2], obs["tilt_x"][3])))
    return fastest


def main() -> None:
    core = pin_to_one_core()
    report = {
        "benchmark": "physics_validation",
        "default": {"timestep_s": MazeConfig().timestep, "impratio": MazeConfig().impratio},
    }
    candidates = []
    for timestep, impratio in [(0.002, 5.0), (0.005, 5.0), (0.01, 1.0), (0.01, 5.0), (0.0125, 5.0)]:
        row = {"timestep_s": timestep, "impratio": impratio, "rolling_over_closed_form": {}}
        for ball in ("hollow", "solid"):
            config = MazeConfig(ball=ball, timestep=timestep, impratio=impratio)
            row["rolling_over_closed_form"][ball] = {
                f"{tilt} rad": round(rolling(config, tilt) / closed_form(config, tilt), 4) for tilt in (0.03, 0.05, 0.1)
            }
        config = MazeConfig(timestep=timestep, impratio=impratio)
        row["tunnelled_shots"] = {f"{v} m/s": "{}/{}".format(*tunnelled(config, v)) for v in (1.0, 2.0, 3.0)}
        row["tray_frames_per_s"] = round(frames_per_second(config))
        candidates.append(row)
        print(json.dumps(row), file=sys.stderr, flush=True)  # progress
    report["candidates"] = candidates
    report["fastest_ball_under_bang_bang_play_m_per_s"] = round(fastest_ball(), 3)
    report["pinned_core"] = core
    report["machine"] = machine()
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
