"""``coplay fit-sim``: calibrate the simulation's drive and ball from recordings, and write the fitted MazeConfig."""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

from coplay.cli.arguments import check_output_file, check_output_folder, number


def latency(text: str) -> str | float:
    """An argument type: "auto", "measured", or a latency in seconds (0 to 1: more than a frame is no latency)."""
    if text in ("auto", "measured"):
        return text
    try:
        return number(low=0.0, high=1.0)(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"must be auto, measured or seconds from 0 to 1, got {text!r}") from None


def add_parser(commands: Any) -> None:
    fit = commands.add_parser(
        "fit-sim",
        help="fit the simulation's drive and ball to recordings and write the fitted MazeConfig",
        description="System identification of the MazeConfig physics from recorded trials: the drive's response "
        "time and actuation delay from the commanded rates against the measured tray motion, then the ball's "
        "sliding and rolling friction and inertia factor by replaying the measured tray motion in MuJoCo. Prints "
        "each parameter with its 95% interval and the residual of every trial.",
    )
    fit.add_argument("recordings", nargs="+", metavar="RECORDING", help="recorded session folders")
    fit.add_argument("-o", "--output", required=True, metavar="FILE", help="where to write the fitted config (TOML)")
    fit.add_argument("--report", metavar="DIR", help="also write fit.json, trials.csv and fit.txt here")
    fit.add_argument("--latency", type=latency, default="auto",
                     help="how old each observed state was when its frame's commands went out: auto (measured "
                          "for a lab session, 0 for a simulated one), measured (from every frame's recorded "
                          "timing) or seconds (default %(default)s)")  # fmt: skip
    fit.add_argument("--rate-filter", type=number(low=0.0, high=1.0), default=None, metavar="SECONDS",
                     help="time constant of the low-pass filter the recorded rates went through (default: the lab "
                          "estimator's for a lab session, 0 for a simulated one)")  # fmt: skip
    fit.add_argument("--drive-input", choices=("auto", "actions", "applied"), default="auto",
                     help="what drove the tray: the seats' actions through the simulation's governor, or the rates "
                          "a real tray applied (default auto: applied for a lab session)")  # fmt: skip
    fit.add_argument("--drive-only", action="store_true", help="fit the drive only, not the ball")
    fit.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    fit.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from coplay.analysis.fit_sim import fit_sim, write_config, write_report
    from coplay.play import recording

    output = check_output_file(args.output, "-o")
    report = None if args.report is None else check_output_folder(args.report, "--report")
    recordings = [recording.load(folder) for folder in args.recordings]  # every folder checked before the work
    began = time.monotonic()

    def progress(line: str) -> None:
        if not args.quiet:
            print(f"coplay fit-sim: [{time.monotonic() - began:5.0f} s] {line}", file=sys.stderr, flush=True)

    result = fit_sim(recordings, latency=args.latency, rate_filter=args.rate_filter, drive_input=args.drive_input,
                     ball=not args.drive_only, progress=progress)  # fmt: skip
    print(result.describe())
    written = [write_config(output, result)]
    if report is not None:
        written += write_report(report, result)
    print("wrote " + ", ".join(str(p) for p in written))
    return 0
