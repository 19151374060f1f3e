"""The lab's safety cases of issue 24, each run on an exact tray with no stops (tests/standins/kinematic_lab.py).

    python tools/lab_safety_cases.py            # one JSON line per case and drive: worst angle, faults raised

Each case drives ``RealTray`` frame by frame with a command sequence, a mocap clock and a timing of the next
command, for the lag drive and the ramp drive (UR's speedL). The worst angle is the largest the tray ever
reached, exactly; the limit is 0.1 rad.
"""

from __future__ import annotations

import json
import logging
import sys
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from coplay.hardware.real_tray import RealTray  # noqa: E402
from tests.standins.kinematic_lab import KinematicTray, Lag, LoggingRobot, Ramp, StampedMocap, VirtualClock  # noqa: E402
from tests.standins.sim_lab import identity_calibration  # noqa: E402

FRAMES = 100


def run(
    commands: Callable[[int], float],
    *,
    drive: Lag | Ramp,
    delay: float = 0.0,
    held_late: Callable[[int], bool] = lambda k: False,
    **mocap: object,
) -> dict:
    """Drive theta by ``commands(k)`` for FRAMES frames; the next command comes at ``hold_until`` where
    ``held_late(k)``. The tray's worst angle and the faults raised."""
    tray = KinematicTray(drive, delay=delay)
    clock = VirtualClock(tray)
    robot = LoggingRobot(tray)
    real = RealTray(robot, StampedMocap(tray, **mocap), identity_calibration(), now=clock.now, sleep=clock.sleep)
    faults: Counter[str] = Counter()
    for k in range(FRAMES):
        result = real.apply(commands(k), 0.0)
        if result.fault:
            faults[result.fault] += 1
        if held_late(k):
            clock.sleep(real.hold_until - clock.now())
    sent = robot.rates_sent()
    return {"worst_rad": round(tray.worst, 6), "faults": dict(faults), "sent_finite": bool(np.isfinite(sent).all())}


def cases() -> dict[str, dict]:
    rng = np.random.default_rng(24)
    randoms = rng.uniform(-1, 1, FRAMES)
    late = {"latency": 0.15, "latency_known": True, "assumed_latency": 0.15}
    return {
        "constant +1, Motive's time back 1 ms a frame": dict(commands=lambda k: 1.0, clock="backward", fault_from=20),
        "constant +1, Motive's time stalled": dict(commands=lambda k: 1.0, clock="stalled", fault_from=20),
        "random commands, Motive's time back": dict(commands=lambda k: randoms[k], clock="backward", fault_from=20),
        "flip every 3 frames, Motive's time back": dict(
            commands=lambda k: (-1.0) ** (k // 3), clock="backward", fault_from=20
        ),
        "flip every frame, held to hold_until, fresh mocap": dict(
            commands=lambda k: (-1.0) ** k, held_late=lambda k: True
        ),
        "flip every frame, held late, mocap 150 ms late (exposure known)": dict(
            commands=lambda k: (-1.0) ** k, held_late=lambda k: True, **late
        ),
        "flip every 2 frames, held late, mocap 150 ms late (exposure known)": dict(
            commands=lambda k: (-1.0) ** (k // 2), held_late=lambda k: True, **late
        ),
        "flip every frame, held late, mocap 150 ms late (arrival only)": dict(
            commands=lambda k: (-1.0) ** k, held_late=lambda k: True, latency=0.15, assumed_latency=0.15
        ),
    }


def main() -> None:
    logging.getLogger("coplay.lab").setLevel(logging.ERROR)  # each fault is counted, not printed
    for name, case in cases().items():
        for drive in (Lag(), Ramp()):
            print(json.dumps({"case": name, "drive": type(drive).__name__.lower(), **run(drive=drive, **case)}))


if __name__ == "__main__":
    main()
