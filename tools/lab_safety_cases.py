"""The lab's safety cases of issue 24, each run on an exact tray with no stops (tests/standins/kinematic_lab.py).

    python tools/lab_safety_cases.py            # one JSON line per case and drive: worst angle, faults raised

Each case drives ``RealTray`` frame by frame with a command sequence, a mocap clock and a timing of the next
command, for the lag drive and the ramp drive (UR's speedL). The worst angle is the largest the tray ever
reached, exactly; the limit is 0.1 rad. tests/test_governor.py asserts the same cases.
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.standins.kinematic_lab import Lag, Ramp, drive_real_tray, issue_24_cases  # noqa: E402


def main() -> None:
    logging.getLogger("coplay.lab").setLevel(logging.ERROR)  # each fault is counted, not printed
    for name, case in issue_24_cases().items():
        for drive in (Lag(), Ramp()):
            print(
                json.dumps(
                    {"case": name, "drive": type(drive).__name__.lower(), **drive_real_tray(drive=drive, **case)}
                )
            )


if __name__ == "__main__":
    main()
