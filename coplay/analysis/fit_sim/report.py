"""The whole fit and its report: ``fit_sim`` reads the recordings, fits the drive and then the ball, and returns a
``FitResult``; ``write_report`` writes it out as JSON, CSV and text."""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from coplay.analysis.fit_sim.ball import BallFit, fit_ball, fitted_config
from coplay.analysis.fit_sim.drive import DriveFit, _drive_errors, fit_drive, replay_drive
from coplay.analysis.fit_sim.estimates import Estimate, Progress
from coplay.analysis.fit_sim.recordings import (
    MIN_FRAMES,
    DriveInput,
    FitError,
    LatencyMode,
    TrialData,
    _check_same_physics,
    _is_lab,
    trials_of,
)
from coplay.core.config import MazeConfig

if TYPE_CHECKING:
    from coplay.play.recording import Recording


@dataclass(frozen=True)
class TrialResidual:
    """How well the fitted model reproduces one trial: RMS errors over its frames."""

    recording: str
    trial: int
    frames: int
    angle_rms: float  # rad: the drive's turn of the tray in each frame against the measured one
    rate_rms: float  # rad/s: the drive's rates (through the estimator's filter, if any) against the measured ones
    ball_rms: float  # m: the ball's one-frame prediction against the measured position (nan: not fitted)


@dataclass(frozen=True)
class FitResult:
    """Everything ``fit_sim`` found: the estimates, each trial's residuals, and the config that reproduces them."""

    recordings: tuple[str, ...]
    drive: DriveFit
    ball: BallFit | None
    trials: tuple[TrialResidual, ...]
    prior: MazeConfig
    config: MazeConfig
    notes: tuple[str, ...] = ()

    @property
    def estimates(self) -> tuple[Estimate, ...]:
        d, b = self.drive, self.ball
        ball = () if b is None else (b.sliding, b.rolling, b.inertia)
        return (d.response_time, d.delay, d.latency, d.loop_delay, *ball)

    def to_dict(self) -> dict[str, Any]:
        from coplay.core.config import config_to_dict

        def plain(row: dict[str, Any]) -> dict[str, Any]:  # strict JSON has no NaN: an unfitted ball's is None
            return {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in row.items()}

        return {
            "recordings": list(self.recordings),
            "drive": dataclasses.asdict(self.drive),
            "ball": None if self.ball is None else dataclasses.asdict(self.ball),
            "trials": [plain(dataclasses.asdict(t)) for t in self.trials],
            "notes": list(self.notes),
            "config": config_to_dict(self.config),
            "prior_config": config_to_dict(self.prior),
        }

    def describe(self) -> str:
        """The report as text: every estimate with its interval, the residuals, and the notes."""
        lines = ["drive (from the commanded rates against the measured tray angles):"]
        lines += [f"  {e.describe()}" for e in self.estimates[:4]]
        d = self.drive
        lines.append(
            f"  residual: turns {d.angle_rms * 1e3:.3g} mrad RMS per frame, rates {d.rate_rms:.3g} rad/s RMS "
            f"({d.left_out} frames left out as outliers)"
        )
        if self.ball is not None:
            b = self.ball
            lines.append("ball (replaying the measured tray motion in MuJoCo, one frame ahead):")
            lines += [f"  {e.describe()}" for e in self.estimates[4:]]
            lines.append(
                f"  residual: {b.rms * 1e3:.3g} mm RMS (the recordings' config: {b.prior_rms * 1e3:.3g} mm; "
                f"{b.left_out} frames left out as outliers)"
            )
        lines.append(f"per trial ({len(self.trials)}): angle mrad, rate rad/s, ball mm RMS")
        for t in self.trials:
            lines.append(
                f"  {t.recording} trial {t.trial} ({t.frames} frames): {t.angle_rms * 1e3:.3g}, {t.rate_rms:.3g}, "
                f"{t.ball_rms * 1e3:.3g}"
            )
        lines += [f"note: {n}" for n in self.notes]
        return "\n".join(lines)


def write_report(folder: str | Path, result: FitResult) -> list[Path]:
    """``fit.json`` (every estimate, residual and note, and both configs), ``trials.csv``, ``fit.txt``."""
    import csv

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    report = folder / "fit.json"
    report.write_text(json.dumps(result.to_dict(), indent=1, allow_nan=False))
    table = folder / "trials.csv"
    with table.open("w", newline="") as out:
        writer = csv.writer(out)
        names = [f.name for f in dataclasses.fields(TrialResidual)]
        writer.writerow(names)
        for t in result.trials:
            writer.writerow([getattr(t, n) for n in names])
    text = folder / "fit.txt"
    text.write_text(result.describe() + "\n")
    return [report, table, text]


def fit_sim(
    recordings: Sequence[Recording],
    *,
    latency: LatencyMode = "auto",
    rate_filter: float | None = None,
    drive_input: DriveInput = "auto",
    ball: bool = True,
    progress: Progress | None = None,
) -> FitResult:
    """Fit the drive, then the ball, to ``recordings``; the result holds the config that reproduces them.

    ``latency``: "auto" (measured from each frame's timing in a lab session, whose person is an OptiTrack human; 0
    for a simulated recording), "measured", or seconds. ``rate_filter``: the time constant (s) of the low-pass
    filter the measured rates went through (None: the lab estimator's ``LabTiming.filter_time`` for a lab session,
    0 for a simulated one). ``drive_input``: what drove the tray (``DriveInput``). ``ball=False`` fits the drive
    only.
    """
    from coplay.clock.timing import DEFAULT_TIMING

    if not recordings:
        raise FitError("no recordings to fit")
    prior = _check_same_physics(recordings)
    trials: list[TrialData] = []
    for recording in recordings:
        trials += trials_of(recording, latency=latency, drive_input=drive_input)
    if not trials:
        raise FitError(f"no trial in {[str(r.path) for r in recordings]} is complete with at least {MIN_FRAMES} "
                       "frames: nothing to fit")  # fmt: skip
    if rate_filter is None:
        lab = [_is_lab(r) for r in recordings]
        if any(lab) and not all(lab):
            raise FitError("some recordings are lab sessions and some are not: give rate_filter for all of them")
        rate_filter = DEFAULT_TIMING.filter_time if all(lab) else 0.0
    if not (math.isfinite(rate_filter) and rate_filter >= 0):
        raise FitError(f"rate_filter must be a finite number of seconds >= 0, got {rate_filter}")
    frames = sum(len(t.states) - 1 for t in trials)
    if progress is not None:
        progress(f"fitting {len(trials)} trials ({frames} frames) from {len(recordings)} recording(s)")
    drive = fit_drive(trials, prior, rate_filter=rate_filter, progress=progress)
    ball_fit, ball_rms = None, np.full(len(trials), math.nan)
    if ball:
        ball_fit, ball_rms = fit_ball(trials, prior, drive, progress=progress)
    config, notes = fitted_config(prior, drive, ball_fit)
    notes += [f"{e.name} ended on a bound of its fit ({e.value:.4g} {e.unit}): the data do not pin it down"
              for e in (drive.response_time, drive.delay, *(() if ball_fit is None else
                        (ball_fit.sliding, ball_fit.rolling, ball_fit.inertia))) if e.at_bound]  # fmt: skip
    if not any(t.measured for t in trials):
        notes.append(f"no measured latency: the observations are taken as {drive.latency.value:g} s old")
    residuals = []
    for trial, rms in zip(trials, ball_rms, strict=True):
        replay = replay_drive(trial, prior, drive.response_time.value, drive.delay.value, rate_filter=rate_filter)
        angle, rate = _drive_errors(trial, replay)
        residuals.append(TrialResidual(trial.recording, trial.index, len(trial.commands),
                                       float(np.sqrt(np.mean(angle**2))), float(np.sqrt(np.mean(rate**2))),
                                       float(rms)))  # fmt: skip
    return FitResult(tuple(str(r.path) for r in recordings), drive, ball_fit, tuple(residuals), prior, config,
                     tuple(notes))  # fmt: skip
