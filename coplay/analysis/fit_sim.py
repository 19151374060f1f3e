"""Calibrating the simulation from recordings: ``MazeConfig``'s drive and ball, fitted by system identification.

``fit_sim(recordings)`` fits, from any recording with the state on every frame (a lab session, or a simulated one):

1. the drive, from the commanded rates against the measured tray motion: the lag time constant
   (``TrayLimits.response_time``) and the actuation delay. ``MujocoTray`` turns each axis by a velocity servo that
   follows the rate command as a first-order lag, after the delay, with the governor
   (``coplay.physics.limits.safe_rate``) cutting each command where its segment starts. ``replay_drive`` is that
   drive in closed form per segment of constant command: MuJoCo's implicit step of the servo, exactly (the hinges'
   armature makes the ball's load negligible), so the fit costs no simulation. It matches each frame's turn of the
   tray and the rates at its end;
2. the ball: the sliding and rolling friction (``MazeConfig.friction[0]`` and ``[2]``) and the inertia factor
   I / (m r^2), by replaying the trials in MuJoCo, batched through ``mujoco.rollout``. The tray follows the fitted
   drive and is put at its measured angles at every frame (the measured tray motion, replayed); the ball is
   predicted one frame ahead from the frame before, where an observer puts the simulated ball at the measured
   position and corrects its velocity by the frame's error. The fit matches those predictions to the measured
   positions: a prediction-error fit, because a whole trial simulated open loop parts from the recording at the
   first wall it meets a step earlier or later (a contact that starts one 10 ms step sooner changes its impulse a
   lot), which leaves a cost too rough for any gradient.

Both are ``mujoco.minimize.least_squares`` (Levenberg-Marquardt with box bounds); the ball's with a soft
(pseudo-Huber) norm, and both leave out the frames far off the fit. ``mujoco.sysid``, built on the same solver,
needs the ``mujoco[sysid]`` extra (scipy, plotly, tabulate, ...), which coplay does not install, and its residuals
are whole open-loop rollouts. The 95% intervals are 1.96 standard deviations of a sandwich covariance clustered over
runs of frames (``_covariance``): ``mujoco.sysid``'s ``calculate_intervals`` (s^2 (J^T J)^-1) takes every residual
as independent, which frames that share an observer's or a drive's errors are not.

The mocap latency (how old the state a frame acts on is when its commands are sent) is measured, not fitted: a
real-time lab frame records it (``frame_timing``, from the cameras' exposure). The tray and the ball are seen in the
same mocap frame, so a latency shifts both alike: from the recorded states and commands it is indistinguishable
from more actuation delay, and only their sum, the loop delay, can be fitted. Given the measured latency of every
frame, the drive's own delay is what is left. The simulation's seats see the state at once, so the written config's
``actuation_delay`` is the whole loop delay (rounded to whole timesteps): the delay a partner meets there is the
one it met in the lab.
"""

from __future__ import annotations

import copy
import dataclasses
import datetime
import json
import math
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from coplay.core.config import MazeConfig, TrayLimits
from coplay.core.config import config_to_toml as config_toml  # fit-sim's output format
from coplay.core.errors import ConfigError, CoplayError
from coplay.core.files import write_atomic
from coplay.physics.limits import safe_rate
from coplay.physics.tray import PHI, PHI_DOT, STATE_NAMES, THETA, THETA_DOT, X, Y

if TYPE_CHECKING:
    import mujoco

    from coplay.play.recording import Recording

__all__ = [
    "BallFit",
    "DriveFit",
    "DriveInput",
    "Estimate",
    "FitError",
    "FitResult",
    "TrialData",
    "TrialResidual",
    "config_toml",
    "fit_ball",
    "fit_drive",
    "fit_sim",
    "fitted_config",
    "inertia_factor",
    "load_config",
    "replay_drive",
    "trials_of",
    "write_config",
    "write_report",
]

Progress = Callable[[str], None]
# How the latency of the observations is known: "auto" (measured for a lab session, 0 for a simulated one),
# "measured" (from every frame's recorded timing), or a number of seconds.
LatencyMode = Literal["auto", "measured"] | float
# What drove the tray: "actions" (the seats' actions, cut by the simulation's governor where each segment starts, as
# MujocoTray carries them out), "applied" (the rates a real tray sent, already cut by its own governor, which allows
# for a command held a watchdog period past its frame), or "auto" (applied for a lab session, else actions).
DriveInput = Literal["auto", "actions", "applied"]

# The columns every frame needs: the state, and the actions that commanded the tray.
NEEDED_COLUMNS = (*STATE_NAMES, "action_tilt_x", "action_tilt_y")
APPLIED_COLUMNS = ("applied_rate_tilt_x", "applied_rate_tilt_y")
# The seat kind of the person in a lab session (partners.optitrack.OptiTrackHuman): its states came from mocap.
LAB_SEAT_KIND = "optitrack-human"
MIN_FRAMES = 3  # observed frames a trial needs to say anything about the dynamics

# Box bounds of the fits (SI units). The delay's upper bound leaves room above the paper's 300 ms worst case.
RESPONSE_TIME_BOUNDS = (1e-3, 1.0)  # s
DELAY_BOUNDS = (0.0, 0.6)  # s
SLIDING_BOUNDS = (0.02, 3.0)
ROLLING_BOUNDS = (0.0, 5e-3)  # m: MuJoCo's rolling friction is a lever arm
INERTIA_BOUNDS = (0.2, 1.0)  # I / (m r^2): 0.4 solid sphere, 2/3 thin shell
# The ball fit's parameters in units of these: each is then of order one, for the solver and its differences.
BALL_SCALES = np.array([0.5, 5e-4, 0.6])
# Central differences of the ball's cost over 10% of those units: a wall contact that starts a step sooner or
# later makes the cost jump a little wherever it happens, and a smaller step reads those jumps as slopes.
BALL_STEP = 0.1
DRIVE_STEP = 5e-4  # s: the drive's cost is smooth but for kinks at whole steps of delay
# Frames whose error is more than this many robust standard deviations are left out of the final fits: a ball that
# went through the diagonal's opening where the model's struck its end, a frame of the lab that ran late.
OUTLIER = 5.0
SOFT = 2.0  # robust standard deviations: the ball's norm is quadratic within, linear beyond
CLUSTER_FRAMES = 10  # frames (2 s) whose errors the intervals let share: longer than the observer's memory
# The ball's observer (position reset to the measurement, the velocity corrected by the frame's error over the
# frame): it keeps the prediction one frame long whatever the parameters, and was stable on every recording tried.
OBSERVER_POSITION, OBSERVER_VELOCITY = 1.0, 1.0


class FitError(CoplayError, ValueError):
    """Recordings that cannot be fitted: a needed column missing or not finite, no usable trial, no frame timing."""


# -- results ---------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Estimate:
    """A fitted (or measured) value with its 95% interval, in SI units; ``prior`` is the recordings' config's."""

    name: str
    value: float
    low: float
    high: float
    unit: str
    prior: float | None = None
    at_bound: bool = False  # the fit ended on a bound of its box: the interval means little

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def describe(self) -> str:
        half = (self.high - self.low) / 2
        prior = "" if self.prior is None else f" (recorded config {self.prior:.4g})"
        bound = " AT ITS BOUND" if self.at_bound else ""
        return f"{self.name} = {self.value:.4g} +- {half:.2g} {self.unit}{prior}{bound}"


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
class TrialData:
    """One trial's frames as the fits use them (float64, SI units).

    ``states`` holds the state before the first frame and after each of the first ``len(states) - 1`` frames (the
    state after the last frame only where the trial ran to a frame's end); ``commands`` the rates (rad/s) that drove
    each frame, through the simulation's governor if ``governed``; ``ages`` how old each observed state after the
    first was when the next frame's commands were sent (s; the state after the last frame takes the mean age).
    """

    recording: str
    index: int
    commands: np.ndarray
    states: np.ndarray
    ages: np.ndarray
    measured: bool = False  # the ages are the recording's measured latencies (else assumed)
    governed: bool = True


@dataclass(frozen=True)
class DriveFit:
    response_time: Estimate
    delay: Estimate  # the drive's own delay: from the commands being sent to the drive acting on them
    loop_delay: Estimate  # delay + latency: what the simulation's actuation_delay reproduces
    latency: Estimate
    rate_filter: float  # s: the measured rates' low-pass time constant the fit assumed
    angle_rms: float  # rad, per frame's turn, over the frames kept
    rate_rms: float  # rad/s
    iterations: int
    left_out: int = 0  # frames left out as outliers


@dataclass(frozen=True)
class BallFit:
    sliding: Estimate
    rolling: Estimate
    inertia: Estimate
    rms: float  # m, over the frames kept
    prior_rms: float  # m: the recordings' own config's one-frame prediction error on those frames, for comparison
    iterations: int
    left_out: int = 0  # frames left out as outliers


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


# -- reading the recordings ---------------------------------------------------------------------------------------


def _is_lab(recording: Recording) -> bool:
    return any(isinstance(s, dict) and s.get("kind") == LAB_SEAT_KIND for s in recording.seats.values())


def trials_of(
    recording: Recording, *, latency: LatencyMode = "auto", drive_input: DriveInput = "auto"
) -> list[TrialData]:
    """The usable trials of ``recording``: complete ones with at least ``MIN_FRAMES`` observed frames.

    Raises ``FitError`` naming the trial and the columns for a needed column that is missing or not finite, and,
    for a measured latency, a trial without its frames' timing.
    """
    if isinstance(latency, str) and latency not in ("auto", "measured"):
        raise FitError(f"latency must be 'auto', 'measured' or seconds, got {latency!r}")
    config = recording.config
    lab = _is_lab(recording)
    measured = latency == "measured" or (latency == "auto" and lab)
    applied = drive_input == "applied" or (drive_input == "auto" and lab)
    needed = (*NEEDED_COLUMNS, *(APPLIED_COLUMNS if applied else ()))
    out = []
    for trial in recording.trials:
        where = f"{recording.path} trial {trial.index}"
        missing = [name for name in needed if name not in trial.table.column_names]
        if missing:
            raise FitError(f"{where}: no column(s) {missing}; fit-sim needs {list(needed)} on every frame")
        if not trial.complete:
            continue
        columns = {name: trial.table.column(name).to_numpy(zero_copy_only=False).astype(np.float64)
                   for name in needed}  # fmt: skip
        bad = [name for name, values in columns.items() if not np.all(np.isfinite(values))]
        if bad:
            raise FitError(f"{where}: column(s) {bad} are missing (not finite) on some frames; fit-sim needs "
                           f"{list(needed)} on every frame")  # fmt: skip
        states = np.stack([columns[name] for name in STATE_NAMES], axis=1)
        reasons = trial.table.column("truncation_reason").to_pylist()
        final = trial.entry.get("final_state")
        # The state after the last frame is at a frame's end only if the trial ran out of time; a goal or a
        # fault ends it within the frame.
        if final is not None and reasons and reasons[-1] == "time_limit":
            final_state = np.asarray(final, dtype=np.float64)
            if final_state.shape == (8,) and np.all(np.isfinite(final_state)):
                states = np.vstack([states, final_state])
        if len(states) - 1 < MIN_FRAMES:
            continue
        if applied:
            commands = np.stack([columns[name] for name in APPLIED_COLUMNS], axis=1)
        else:
            actions = np.stack([columns["action_tilt_x"], columns["action_tilt_y"]], axis=1)
            commands = np.clip(actions, -1.0, 1.0) * config.limits.max_rate
        observed = len(states) - 1
        if measured:
            by_frame = {int(row["frame"]): 1e-3 * float(row["latency_ms"]) for row in trial.frame_timing()}
            if not by_frame:
                raise FitError(f"{where}: no frame timing (latency_ms) to measure the mocap latency from: it was not "
                               "recorded by a real-time tray; give the latency in seconds instead")  # fmt: skip
            # A frame that faulted before its command was sent has no timing: it takes the trial's mean.
            mean = float(np.mean(list(by_frame.values())))
            ages = np.array([by_frame.get(k, mean) for k in range(1, observed + 1)])
        else:
            ages = np.full(observed, 0.0 if latency == "auto" else float(latency))
        if not np.all(np.isfinite(ages)) or np.any(ages < 0):
            raise FitError(f"{where}: a latency that is not a finite number of seconds >= 0")
        out.append(TrialData(str(recording.path), trial.index, commands, states, ages, measured, not applied))
    return out


def _check_same_physics(recordings: Sequence[Recording]) -> MazeConfig:
    """The recordings' shared config; FitError naming the field where two recordings' physics differ."""
    first = recordings[0].config
    rules = {"max_frames", "goal_reward", "step_reward", "human_gain", "capture_radius", "capture_speed",
             "sensor_position_noise", "sensor_velocity_noise", "sensor_dropout"}  # fmt: skip
    for other in recordings[1:]:
        for f in dataclasses.fields(MazeConfig):
            if f.name not in rules and getattr(other.config, f.name) != getattr(first, f.name):
                raise FitError(
                    f"{other.path} was recorded with another {f.name} ({getattr(other.config, f.name)!r}) than "
                    f"{recordings[0].path} ({getattr(first, f.name)!r}): fit recordings of one maze together"
                )
    return first


# -- the drive ------------------------------------------------------------------------------------------------------


def drive_limits(limits: TrayLimits, response_time: float) -> TrayLimits:
    """``limits`` with another response time, the acceleration cap raised where TrayLimits' rule needs it."""
    accel = max(limits.max_accel, limits.max_rate / response_time * (1 + 1e-9))  # a hair over: rounding
    return dataclasses.replace(limits, response_time=response_time, max_accel=accel)


@dataclass(frozen=True)
class _Segments:
    """One axis's motion as segments of constant servo command: start step, angle, rate and filtered rate there."""

    start: np.ndarray
    angle: np.ndarray
    rate: np.ndarray
    seen: np.ndarray  # the rate through the estimator's low-pass filter
    command: np.ndarray


def _segments(
    commands: Sequence[float],
    angle: float,
    rate: float,
    tau: float,
    delay_steps: int,
    config: MazeConfig,
    filt: float,
    governed: bool = True,
) -> _Segments:
    """``MujocoTray.apply`` for one axis, frame after frame: the governor at each segment's start (if
    ``governed``), then the lag.

    With implicit integration the servo's rate after j steps at command u is u + (v - u) a^j, a = tau / (tau + h),
    and the angle moves by h j u + (v - u) tau (1 - a^j). The filtered rate y (y += (1 - b)(v - y) each step,
    b = filt / (filt + h)) is b^j y + u (1 - b^j) + (v - u)(1 - b) a (b^j - a^j) / (b - a).
    """
    n, h = config.steps_per_frame, config.timestep
    late, early = divmod(delay_steps, n)
    limits = drive_limits(config.limits, tau)
    a = tau / (tau + h)
    b = filt / (filt + h)
    if abs(b - a) < 1e-9:
        b = a - 1e-9  # the closed form's limit; a hair off it is as good
    history = [rate] * (late + 1)  # MujocoTray.reset fills its deque with the starting rates
    th, v, y = angle, rate, rate
    starts, angles, rates, seens, commanded = [], [], [], [], []
    step = 0
    for command in commands:
        history.append(command)
        parts = ((history[-2 - late], early), (history[-1 - late], n - early)) if early else ((history[-1], n),)
        for held, steps in parts:
            u = safe_rate(th, v, held, steps * h, limits) if governed else held
            starts.append(step)
            angles.append(th)
            rates.append(v)
            seens.append(y)
            commanded.append(u)
            aj, bj = a**steps, b**steps
            th = th + h * steps * u + (v - u) * tau * (1.0 - aj)
            y = bj * y + u * (1.0 - bj) + (v - u) * (1.0 - b) * a * (bj - aj) / (b - a)
            v = u + (v - u) * aj
            step += steps
    # After the last frame nothing was commanded that the recording knows of: the servo is taken to hold its rate.
    starts.append(step)
    angles.append(th)
    rates.append(v)
    seens.append(y)
    commanded.append(v)
    return _Segments(np.array(starts, float), np.array(angles), np.array(rates), np.array(seens), np.array(commanded))


def _sample(seg: _Segments, tau: float, h: float, filt: float, at: np.ndarray) -> tuple[np.ndarray, ...]:
    """Angle, rate, filtered rate and servo command at (fractional) steps ``at``."""
    a, b = tau / (tau + h), filt / (filt + h)
    if abs(b - a) < 1e-9:
        b = a - 1e-9
    i = np.clip(np.searchsorted(seg.start, at, side="right") - 1, 0, len(seg.start) - 1)
    j = np.maximum(at - seg.start[i], 0.0)
    u, v = seg.command[i], seg.rate[i]
    aj, bj = a**j, b**j
    angle = seg.angle[i] + h * j * u + (v - u) * tau * (1.0 - aj)
    rate = u + (v - u) * aj
    seen = bj * seg.seen[i] + u * (1.0 - bj) + (v - u) * (1.0 - b) * a * (bj - aj) / (b - a)
    return angle, rate, seen, u


@dataclass(frozen=True)
class DriveReplay:
    """A trial's tray motion under a drive: at the observation times, and the servo command on every step."""

    angle: np.ndarray  # (observations, 2) rad, theta then phi, at the times the states were observed
    seen_rate: np.ndarray  # (observations, 2) rad/s, through the rate filter
    step_angle: np.ndarray  # (steps + 1, 2) rad at every physics step
    step_rate: np.ndarray  # (steps + 1, 2) rad/s
    control: np.ndarray  # (steps, 2) rad/s: the servo command of every step (MuJoCo's ctrl)


def replay_drive(
    trial: TrialData,
    config: MazeConfig,
    response_time: float,
    delay: float,
    *,
    rate_filter: float = 0.0,
    extra_steps: int = 0,
) -> DriveReplay:
    """The tray's motion in ``trial`` with this drive (``MujocoTray``'s, exactly, for a delay of whole steps).

    A delay between whole steps blends the two neighbouring ones, so the cost is continuous in it. The observed
    state k (k >= 1) is taken ``trial.ages[k - 1]`` s before frame k's commands were sent. ``extra_steps`` more
    steps (at the last command) are replayed past the last frame.
    """
    n, h = config.steps_per_frame, config.timestep
    frames = len(trial.commands)
    total = frames * n + extra_steps
    at = np.arange(1, len(trial.states)) * n - trial.ages / h
    steps = np.arange(total + 1, dtype=float)
    m = int(math.floor(delay / h + 1e-9))
    f = delay / h - m
    angle, seen = np.zeros((len(at), 2)), np.zeros((len(at), 2))
    step_angle, step_rate = np.zeros((total + 1, 2)), np.zeros((total + 1, 2))
    control = np.zeros((total + 1, 2))
    s0 = trial.states[0]
    for axis, (a_col, r_col) in enumerate(((THETA, THETA_DOT), (PHI, PHI_DOT))):
        for weight, whole in ((1.0 - f, m), (f, m + 1)):
            if weight <= 0.0:
                continue
            seg = _segments(trial.commands[:, axis].tolist(), s0[a_col], s0[r_col], response_time, whole, config,
                            rate_filter, trial.governed)  # fmt: skip
            obs_angle, _, obs_seen, _ = _sample(seg, response_time, h, rate_filter, at)
            angle[:, axis] += weight * obs_angle
            seen[:, axis] += weight * obs_seen
            sa, sr, _, su = _sample(seg, response_time, h, rate_filter, steps)
            step_angle[:, axis] += weight * sa
            step_rate[:, axis] += weight * sr
            control[:, axis] += weight * su
    return DriveReplay(angle, seen, step_angle, step_rate, control[:-1])


def _covariance(residual: np.ndarray, jacobian: np.ndarray, clusters: np.ndarray, soft: float | None) -> np.ndarray:
    """The parameters' covariance at the optimum (in the solver's units), robust to what the textbook one is not.

    The textbook s^2 (J^T J)^-1 (``mujoco.sysid.calculate_intervals``'s) takes every residual as independent with
    one variance. Here successive frames share errors (the observer carries each into the next prediction, a real
    drive's slips last a while) and the residuals' spread differs between frames (along a wall, in the open), so
    this is the M-estimator's sandwich A^-1 B A^-1, with A = J^T diag(psi') J and B the outer products of
    J^T psi summed within each cluster of residuals (``clusters``: an id per residual, runs of frames), psi the
    norm's derivative (r, or r / sqrt(1 + (r / soft)^2) for the soft norm).
    """
    r, J = residual, jacobian
    if soft is None:
        psi, dpsi = r, np.ones_like(r)
    else:
        w = 1.0 / np.sqrt(1.0 + (r / soft) ** 2)
        psi, dpsi = r * w, w**3
    a = np.linalg.pinv(J.T @ (dpsi[:, None] * J))
    ids, where = np.unique(clusters, return_inverse=True)
    scores = np.zeros((len(ids), J.shape[1]))
    np.add.at(scores, where, J * psi[:, None])
    used = scores[np.any(scores != 0, axis=1)]
    c, p = len(used), J.shape[1]
    b = used.T @ used * (c / max(c - p, 1))  # the small-sample correction of clustered sandwiches
    return a @ b @ a


def _frame_clusters(frames: Sequence[int], per: int, block: int = CLUSTER_FRAMES) -> np.ndarray:
    """A cluster id for each residual: ``per`` residuals a frame, each trial's frames in runs of ``block``."""
    ids, start = [], 0
    for count in frames:
        ids.append(start + np.arange(count) // block)
        start += count // block + 1
    return np.repeat(np.concatenate(ids), per)


def _estimate(
    name: str, value: float, sd: float, unit: str, prior: float | None, bounds: tuple[float, float]
) -> Estimate:
    span = bounds[1] - bounds[0]
    at_bound = min(value - bounds[0], bounds[1] - value) < 1e-6 * span
    return Estimate(name, value, value - 1.96 * sd, value + 1.96 * sd, unit, prior, bool(at_bound))


def _least_squares(
    x0: np.ndarray,
    residual: Callable[[np.ndarray], np.ndarray],
    jacobian: Callable[[np.ndarray, np.ndarray], np.ndarray],
    bounds: tuple[np.ndarray, np.ndarray],
    what: str,
    progress: Progress | None,
    max_iter: int,
    soft: float | None = None,
) -> tuple[np.ndarray, int]:
    """``mujoco.minimize.least_squares``; with ``soft``, of the pseudo-Huber norm that is quadratic within ``soft``
    of zero and linear beyond (``_soft_l1``)."""
    from mujoco import minimize

    def report(trace: Sequence[Any]) -> None:
        if progress is not None:
            progress(f"{what}: iteration {len(trace)}, cost {2 * float(trace[-1].objective):.6g}")

    norm = minimize.Quadratic() if soft is None else _soft_l1(soft)
    # A regulariser that grows tenfold on a failed step (not 1.26-fold): each try costs a whole replay.
    x, trace = minimize.least_squares(x0, residual, bounds=[bounds[0], bounds[1]], jacobian=jacobian, norm=norm,
                                      xtol=1e-4, gtol=1e-10, mu_factor=10.0, max_iter=max_iter, verbose=0,
                                      iter_callback=report)  # fmt: skip
    return np.asarray(x, dtype=np.float64).ravel(), len(trace)


def _soft_l1(delta: float) -> Any:
    """The pseudo-Huber norm sum(delta^2 (sqrt(1 + (r / delta)^2) - 1)), a ``mujoco.minimize.Norm``.

    Its Hessian is the Gauss-Newton one with each residual weighted by 1 / sqrt(1 + (r / delta)^2) (iteratively
    reweighted least squares): a frame whose error is many deltas off counts as if it were about delta off.
    """
    from mujoco import minimize

    class SoftL1(minimize.Norm):
        def value(self, r: np.ndarray) -> np.float64:
            return np.float64(np.sum(delta**2 * (np.sqrt(1.0 + (r / delta) ** 2) - 1.0)))

        def grad_hess(self, r: np.ndarray, proj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            w = 1.0 / np.sqrt(1.0 + (r / delta) ** 2)
            return proj.T @ (w * r), proj.T @ (w * proj)

    return SoftL1()


def fit_drive(
    trials: Sequence[TrialData],
    config: MazeConfig,
    *,
    rate_filter: float = 0.0,
    progress: Progress | None = None,
    max_iter: int = 30,
) -> DriveFit:
    """The drive's response time and delay that best reproduce the trials' tray turns and rates.

    A coarse grid picks the start; then two least-squares fits. The second weights each of the four channels (each
    axis's turns and rates) by its robust spread in the first, so that none dominates by its units or its noise
    alone, and leaves out the frames more than ``OUTLIER`` robust spreads off (a frame that ran late, a glitch).
    """
    lo = np.array([RESPONSE_TIME_BOUNDS[0], DELAY_BOUNDS[0]])
    hi = np.array([RESPONSE_TIME_BOUNDS[1], DELAY_BOUNDS[1]])
    weight = np.array([1e3, 1e3, 1e2, 1e2])  # per rad and per rad/s: the first round's
    keep: np.ndarray | None = None

    def channels(x: np.ndarray) -> np.ndarray:
        """(frames, 4): each frame's errors in theta's and phi's turns, then in their rates."""
        tau, delay = float(x[0]), float(x[1])
        errors = [_drive_errors(trial, replay_drive(trial, config, tau, delay, rate_filter=rate_filter))
                  for trial in trials]  # fmt: skip
        return np.concatenate([np.hstack(e) for e in errors])

    def residual(x: np.ndarray) -> np.ndarray:
        columns = np.asarray(x, dtype=np.float64)
        columns = columns[:, None] if columns.ndim == 1 else columns
        out = []
        for j in range(columns.shape[1]):
            r = channels(columns[:, j]) * weight
            out.append((r if keep is None else r * keep).ravel())
        return np.stack(out, axis=1)

    def jacobian(x: np.ndarray, r: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64).ravel()
        cols = []
        for i in range(2):
            step = np.zeros(2)
            step[i] = DRIVE_STEP
            up, down = np.minimum(x + step, hi), np.maximum(x - step, lo)
            cols.append((residual(up)[:, 0] - residual(down)[:, 0]) / (up[i] - down[i]))
        return np.stack(cols, axis=1)

    # The start: the best of a coarse grid (the delay's cost can have a shallow second dip a frame away).
    grid = [(tau, delay) for tau in (0.01, 0.04, 0.12) for delay in np.arange(0.0, 0.42, 0.04)]
    costs = [float(np.sum(residual(np.array(g))[:, 0] ** 2)) for g in grid]
    x = np.array(grid[int(np.argmin(costs))])
    x, iterations = _least_squares(x, residual, jacobian, (lo, hi), "drive", progress, max_iter)
    spread = _robust_spread(channels(x))
    weight = 1.0 / spread
    keep = np.abs(channels(x)) <= OUTLIER * spread
    x, its = _least_squares(x, residual, jacobian, (lo, hi), "drive", progress, max_iter)
    iterations += its
    left_out = int(np.sum(~keep.all(axis=1)))
    r = residual(x)[:, 0]
    cov = _covariance(r, jacobian(x, r), _frame_clusters([len(t.states) - 1 for t in trials], 4), None)
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    errors = channels(x)[keep.all(axis=1)]
    angle, rate = errors[:, :2], errors[:, 2:]
    latency = _latency(trials)
    tau_est = _estimate("response_time", float(x[0]), float(sd[0]), "s", config.limits.response_time,
                        RESPONSE_TIME_BOUNDS)  # fmt: skip
    own_est = _estimate("actuation_delay", float(x[1]), float(sd[1]), "s", config.actuation_delay, DELAY_BOUNDS)
    # The loop delay: the drive's own plus the measured latency (their uncertainties add).
    loop = own_est.value + latency.value
    loop_sd = math.hypot(float(sd[1]), (latency.high - latency.low) / 3.92)
    loop_est = Estimate("loop_delay", loop, loop - 1.96 * loop_sd, loop + 1.96 * loop_sd, "s", config.actuation_delay,
                        own_est.at_bound)  # fmt: skip
    return DriveFit(tau_est, own_est, loop_est, latency, rate_filter, float(np.sqrt(np.mean(angle**2))),
                    float(np.sqrt(np.mean(rate**2))), iterations, left_out)  # fmt: skip


def _robust_spread(errors: np.ndarray) -> np.ndarray:
    """Each column's standard deviation as its median absolute value tells it (1.4826 MAD about 0), floored."""
    return np.maximum(1.4826 * np.median(np.abs(errors), axis=0), 1e-9)


def _drive_errors(trial: TrialData, replay: DriveReplay) -> tuple[np.ndarray, np.ndarray]:
    """The replayed drive's errors: in each frame's turn of the tray (rad), and in the rates (rad/s).

    The turn, not the angle: the angle integrates every error before it, and a real drive's slips (a frame that ran
    late, a command cut short) would add up over a trial, where each frame's turn says what the drive did then.
    """
    start = trial.states[:1, [THETA, PHI]]
    turned = np.diff(np.vstack([start, replay.angle]), axis=0)
    measured = np.diff(trial.states[:, [THETA, PHI]], axis=0)
    return turned - measured, replay.seen_rate - trial.states[1:, [THETA_DOT, PHI_DOT]]


def _latency(trials: Sequence[TrialData]) -> Estimate:
    """The mean latency over every frame that measured it, with the interval of that mean (as assumed where none
    did)."""
    values = np.concatenate([t.ages for t in trials if t.measured] or [np.zeros(0)])
    if values.size == 0:
        assumed = float(np.mean(np.concatenate([t.ages for t in trials])))
        return Estimate("latency", assumed, assumed, assumed, "s")
    mean = float(values.mean())
    sem = float(values.std(ddof=1) / math.sqrt(values.size)) if values.size > 1 else 0.0
    return Estimate("latency", mean, mean - 1.96 * sem, mean + 1.96 * sem, "s")


# -- the ball -------------------------------------------------------------------------------------------------------


def inertia_factor(config: MazeConfig) -> float:
    """The ball's I / (m r^2) in ``config``: 0.4 solid, towards 2/3 for a thinner shell."""
    from coplay.physics.mjcf import ball_inertia

    return ball_inertia(config) / (config.ball_mass * config.ball_radius**2)


class _BallReplay:
    """The trials replayed in MuJoCo for the ball fit: every trial and parameter set in one batch per frame."""

    def __init__(self, trials: Sequence[TrialData], config: MazeConfig, drive: DriveFit, *, rate_filter: float) -> None:
        import mujoco
        import mujoco.rollout

        from coplay.physics.mjcf import build_mjcf
        from coplay.physics.mujoco_tray import MujocoTray

        self.config = config = config.replace(limits=drive_limits(config.limits, drive.response_time.value))
        self.model = mujoco.MjModel.from_xml_string(build_mjcf(config, render_size=16))
        self.tray = MujocoTray(config, model=self.model)
        self.data = mujoco.MjData(self.model)
        self.scratch = mujoco.MjData(self.model)
        self.runner = mujoco.rollout.Rollout(nthread=0)
        self.ball = self.model.body("ball").id
        self.mass = float(self.model.body_mass[self.ball])
        self.spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        size = mujoco.mj_stateSize
        self.qpos = size(self.model, mujoco.mjtState.mjSTATE_TIME)  # where qpos starts in a state vector
        self.qvel = self.qpos + self.model.nq
        n, h = config.steps_per_frame, config.timestep
        self.n, self.h, self.radius = n, h, config.ball_radius
        self.trials = list(trials)
        nt = len(trials)
        k = max(len(t.states) for t in trials)
        self.k = k
        self.observed = np.zeros((nt, k, 2))
        self.mask = np.zeros((nt, k), dtype=bool)  # the observations there are
        self.keep = np.ones((nt, k - 1), dtype=bool)  # those after the start that the fit uses
        # The (fractional) step at which each state was observed, and the whole step the replay stops at to take
        # it up: each trial its own, as its latencies were; the batch steps as far as the longest of them.
        self.when = np.zeros((nt, k))
        for i, trial in enumerate(trials):
            ages = np.full(k - 1, float(np.mean(trial.ages)))
            ages[: len(trial.ages)] = trial.ages
            self.when[i, 1:] = np.arange(1, k) * n - ages / h
        self.bounds = np.maximum.accumulate(np.ceil(self.when - 1e-9).astype(int), axis=1)
        self.bounds[:, 1:] = np.maximum(self.bounds[:, 1:], self.bounds[:, :-1] + 1)
        total = k * n + n + 2
        self.control = np.zeros((nt, total, 2))
        self.offset = np.zeros((nt, k, 2))  # measured minus replayed tray angle at each observation
        self.angle_at = np.zeros((nt, k, 2))
        self.rate_at = np.zeros((nt, k, 2))
        starts = []
        for i, trial in enumerate(trials):
            replay = replay_drive(trial, config, drive.response_time.value, drive.delay.value,
                                  rate_filter=rate_filter, extra_steps=total - len(trial.commands) * n)  # fmt: skip
            m = len(trial.states)
            self.observed[i, :m] = trial.states[:, [X, Y]]
            self.mask[i, :m] = True
            self.keep[i, m - 1 :] = False
            self.control[i] = replay.control[:total]
            b = self.bounds[i]
            self.angle_at[i] = replay.step_angle[b]
            self.rate_at[i] = replay.step_rate[b]
            measured = trial.states[:, [THETA, PHI]]
            self.offset[i, 1:m] = measured[1:] - replay.angle
            start = trial.states[0].copy()
            start[[THETA, PHI]] = replay.step_angle[0]
            start[[THETA_DOT, PHI_DOT]] = replay.step_rate[0]
            starts.append(start)
        self.initial = np.zeros((nt, size(self.model, self.spec)))
        for i, state in enumerate(starts):
            self.tray.reset(state, check=False)
            mujoco.mj_getState(self.model, self.tray.data, self.initial[i], self.spec)

    def model_with(self, params: np.ndarray) -> mujoco.MjModel:
        import mujoco

        sliding, rolling, inertia = (float(v) for v in params)
        model = copy.copy(self.model)
        model.pair_friction[:, 0:2] = sliding
        model.pair_friction[:, 3:5] = rolling
        model.body_inertia[self.ball] = inertia * self.mass * self.radius**2
        mujoco.mj_setConst(model, self.scratch)  # a free body's mass matrix is cached at compile time (dof_M0)
        return model

    def predict(self, params: Sequence[np.ndarray]) -> np.ndarray:
        """The ball's one-frame predictions of every observed position, for each parameter set: (R, trials, k, 2)."""
        nt, k, n = len(self.trials), self.k, self.n
        models = [m for p in params for m in [self.model_with(p)] for _ in range(nt)]
        reps = len(params)
        state = np.tile(self.initial, (reps, 1))
        when_all = np.tile(self.when, (reps, 1))
        bounds = np.tile(self.bounds, (reps, 1))
        control = np.tile(self.control, (reps, 1, 1))
        observed = np.tile(self.observed, (reps, 1, 1))
        mask = np.tile(self.mask, (reps, 1))
        offset = np.tile(self.offset, (reps, 1, 1))
        angle_at, rate_at = np.tile(self.angle_at, (reps, 1, 1)), np.tile(self.rate_at, (reps, 1, 1))
        pred = np.zeros((reps * nt, k, 2))
        pred[:, 0] = observed[:, 0]
        qp, qv = self.qpos, self.qvel
        rows = np.arange(reps * nt)
        frame_time = n * self.h
        longest = int((bounds[:, 1:] - bounds[:, :-1]).max())
        for j in range(1, k):
            begin = bounds[:, j - 1]
            # Each trial's steps from its boundary j-1 to j (about n: its latencies vary), padded to the longest.
            idx = begin[:, None] + np.arange(longest + 1)[None, :]
            steps_ctrl = control[rows[:, None], np.minimum(idx, control.shape[1] - 1)]
            out, _ = self.runner.rollout(models, self.data, state, steps_ctrl)
            when = when_all[:, j]  # the observation's (fractional) step
            low = np.floor(when).astype(int)
            frac = when - low
            s_low = np.where((low > begin)[:, None], out[rows, np.maximum(low - begin - 1, 0)], state)
            s_high = out[rows, low - begin]
            xy_low, xy_high = _tray_xy(s_low, qp), _tray_xy(s_high, qp)
            pred[:, j] = xy_low + frac[:, None] * (xy_high - xy_low)
            new = out[rows, bounds[:, j] - begin - 1].copy()
            # Replay the measured tray: its angles where they were measured (the replayed motion's offset to them
            # carried over the few ms from the observation to the boundary), the ball carried along in the tray.
            old_rot = _rotations(new[:, qp], new[:, qp + 1])
            target = angle_at[:, j] + offset[:, j]
            new[:, qp], new[:, qp + 1] = target[:, 0], target[:, 1]
            new[:, qv], new[:, qv + 1] = rate_at[:, j, 0], rate_at[:, j, 1]
            rot = _rotations(target[:, 0], target[:, 1])
            turn = rot @ old_rot.transpose(0, 2, 1)
            ball_pos, ball_vel = slice(qp + 2, qp + 5), slice(qv + 2, qv + 5)
            spin = slice(qv + 5, qv + 8)
            world_spin = _quat_rotate(new[:, qp + 5 : qp + 9], new[:, spin])  # a free joint's spin is in its body frame
            new[:, ball_pos] = np.einsum("bij,bj->bi", turn, new[:, ball_pos])
            new[:, ball_vel] = np.einsum("bij,bj->bi", turn, new[:, ball_vel])
            world_spin = np.einsum("bij,bj->bi", turn, world_spin)
            # The observer: the ball to the measured position, its velocity (and rolling spin) by the error per frame.
            error = np.where(mask[:, j, None], observed[:, j] - pred[:, j], 0.0)
            zeros = np.zeros(len(error))
            shift = np.stack([OBSERVER_POSITION * error[:, 0], OBSERVER_POSITION * error[:, 1], zeros], 1)
            dv = np.stack([OBSERVER_VELOCITY * error[:, 0], OBSERVER_VELOCITY * error[:, 1], zeros], 1) / frame_time
            dspin = np.stack([-dv[:, 1], dv[:, 0], zeros], 1) / self.radius
            new[:, ball_pos] += np.einsum("bij,bj->bi", rot, shift)
            new[:, ball_vel] += np.einsum("bij,bj->bi", rot, dv)
            new[:, spin] = world_spin + np.einsum("bij,bj->bi", rot, dspin)
            new[:, qp + 5 : qp + 9] = (1.0, 0.0, 0.0, 0.0)  # the body frame is the world's again
            state = new
        return pred.reshape(reps, nt, k, 2)

    def residuals(self, predicted: np.ndarray) -> np.ndarray:
        """(R, trials, k, 2) predictions -> (R, residuals) in m, the first observation (the start) left out, and
        every one not in ``keep`` (outliers, and the padding past a trial's end) zero."""
        keep = np.zeros_like(self.mask)
        keep[:, 1:] = self.keep
        diff = (predicted - self.observed[None]) * keep[None, :, :, None]
        return diff[:, :, 1:].reshape(len(predicted), -1)


def _rotations(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Rx(theta) Ry(phi) for each pair: (B, 3, 3) (``coplay.physics.tray.tray_rotation``, batched)."""
    ct, st, cp, sp = np.cos(theta), np.sin(theta), np.cos(phi), np.sin(phi)
    zero = np.zeros_like(theta)
    return np.stack(
        [np.stack([cp, zero, sp], -1), np.stack([st * sp, ct, -st * cp], -1), np.stack([-ct * sp, st, ct * cp], -1)],
        axis=1,
    )


def _tray_xy(states: np.ndarray, qp: int) -> np.ndarray:
    """The ball's (x, y) in the tray frame from MuJoCo state vectors (MujocoTray._read's rotation)."""
    theta, phi = states[:, qp], states[:, qp + 1]
    px, py, pz = states[:, qp + 2], states[:, qp + 3], states[:, qp + 4]
    ct, st, cp, sp = np.cos(theta), np.sin(theta), np.cos(phi), np.sin(phi)
    return np.stack([cp * px + st * sp * py - ct * sp * pz, ct * py + st * pz], axis=1)


def _quat_rotate(quat: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """Rotate body-frame ``vectors`` by unit quaternions (w, x, y, z) into the world frame."""
    w, xyz = quat[:, :1], quat[:, 1:]
    t = 2.0 * np.cross(xyz, vectors)
    return vectors + w * t + np.cross(xyz, t)


def fit_ball(
    trials: Sequence[TrialData],
    config: MazeConfig,
    drive: DriveFit,
    *,
    progress: Progress | None = None,
    max_iter: int = 20,
) -> tuple[BallFit, np.ndarray]:
    """The ball's sliding and rolling friction and inertia factor; also each trial's RMS prediction error (m)."""
    replay = _BallReplay(trials, config, drive, rate_filter=drive.rate_filter)
    prior = np.array([config.friction[0], config.friction[2], inertia_factor(config)])
    lo = np.array([SLIDING_BOUNDS[0], ROLLING_BOUNDS[0], INERTIA_BOUNDS[0]]) / BALL_SCALES
    hi = np.array([SLIDING_BOUNDS[1], ROLLING_BOUNDS[1], INERTIA_BOUNDS[1]]) / BALL_SCALES

    def residual(x: np.ndarray) -> np.ndarray:
        columns = np.asarray(x, dtype=np.float64)
        columns = columns[:, None] if columns.ndim == 1 else columns
        params = [columns[:, j] * BALL_SCALES for j in range(columns.shape[1])]
        return replay.residuals(replay.predict(params)).T / 1e-3  # in mm: of order one

    def jacobian(x: np.ndarray, r: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64).ravel()
        points, widths = [], []
        for i in range(3):
            step = np.zeros(3)
            step[i] = BALL_STEP
            up, down = np.minimum(x + step, hi), np.maximum(x - step, lo)
            points += [up, down]
            widths.append(up[i] - down[i])
        values = residual(np.stack(points, axis=1))
        return np.stack([(values[:, 2 * i] - values[:, 2 * i + 1]) / widths[i] for i in range(3)], axis=1)

    x0 = np.clip(prior / BALL_SCALES, lo, hi)
    valid = replay.mask[:, 1:]

    def inliers(x: np.ndarray, limit: float) -> tuple[np.ndarray, float]:
        """The frames whose error is within ``limit`` robust standard deviations, and that deviation (mm, per
        coordinate: a normal 2-D error's median length is 1.177 of them)."""
        kept, replay.keep = replay.keep, valid  # every frame's error, the ones left out so far too
        errors = np.linalg.norm(residual(x)[:, 0].reshape(*valid.shape, 2), axis=2)
        replay.keep = kept
        sigma = max(float(np.median(errors[valid])) / 1.177, 1e-6)
        return valid & (errors <= limit * sigma), sigma

    # Far from the fit every error is larger: a looser cut at the start, the final one after a first fit. The
    # norm is soft beyond two deviations: a frame where a wall contact starts a step earlier or later in one
    # variant than another (its error jumps by millimetres for a 1% change) then moves the fit little.
    replay.keep, sigma = inliers(x0, 2 * OUTLIER)
    x, iterations = _least_squares(x0, residual, jacobian, (lo, hi), "ball", progress, max_iter, SOFT * sigma)
    replay.keep, sigma = inliers(x, OUTLIER)
    x, its = _least_squares(x, residual, jacobian, (lo, hi), "ball", progress, max_iter, SOFT * sigma)
    iterations += its
    prior_r = residual(x0)[:, 0]
    r = residual(x)[:, 0]
    cov = _covariance(r, jacobian(x, r), _frame_clusters([valid.shape[1]] * len(trials), 2), SOFT * sigma)
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0)) * BALL_SCALES
    value = x * BALL_SCALES
    names = (("sliding_friction", "", SLIDING_BOUNDS), ("rolling_friction", "m", ROLLING_BOUNDS),
             ("inertia_factor", "", INERTIA_BOUNDS))  # fmt: skip
    est = [_estimate(name, float(value[i]), float(sd[i]), unit, float(prior[i]), bounds)
           for i, (name, unit, bounds) in enumerate(names)]  # fmt: skip
    per_trial = (r * 1e-3).reshape(len(trials), -1)
    counts = replay.keep.sum(axis=1) * 2
    trial_rms = np.sqrt(np.sum(per_trial**2, axis=1) / np.maximum(counts, 1))
    rms = float(np.sqrt(np.sum(r**2) / max(1, counts.sum()))) * 1e-3
    prior_rms = float(np.sqrt(np.sum(prior_r**2) / max(1, counts.sum()))) * 1e-3
    left_out = int(valid.sum() - replay.keep.sum())
    return BallFit(est[0], est[1], est[2], rms, prior_rms, iterations, left_out), trial_rms


# -- the config ------------------------------------------------------------------------------------------------------


def _shell_for(factor: float, radius: float) -> float:
    """The shell thickness (m) whose ball has inertia factor ``factor`` (in (0.4, 2/3)), by bisection."""

    def of(inner: float) -> float:  # I / (m r^2) of a shell with inner radius inner * r
        return 0.4 * (1 - inner**5) / (1 - inner**3)

    low, high = 0.0, 1.0 - 1e-12
    for _ in range(100):
        mid = (low + high) / 2
        low, high = (mid, high) if of(mid) < factor else (low, mid)
    return radius * (1 - (low + high) / 2)


def fitted_config(prior: MazeConfig, drive: DriveFit, ball: BallFit | None) -> tuple[MazeConfig, list[str]]:
    """``prior`` with the fitted physics, and notes on every value that had to be changed to be written."""
    notes = []
    tau = drive.response_time.value
    limits = drive_limits(prior.limits, tau)
    if limits.max_accel != prior.limits.max_accel:
        notes.append(f"max_accel raised from {prior.limits.max_accel:g} to {limits.max_accel:.4g} rad/s^2, "
                     f"as TrayLimits needs for a response time of {tau:.4g} s")  # fmt: skip
    h = prior.timestep
    loop = drive.loop_delay.value
    delay = round(loop / h) * h
    delay = round(delay, 12)
    notes.append(f"actuation_delay written as {delay:.4g} s: the fitted loop delay {loop:.4g} s (drive "
                 f"{drive.delay.value:.4g} s + mocap latency {drive.latency.value:.4g} s) to whole "
                 f"{h:g} s timesteps")  # fmt: skip
    changes: dict[str, Any] = {"limits": limits, "actuation_delay": delay}
    if ball is not None:
        changes["friction"] = (ball.sliding.value, prior.friction[1], ball.rolling.value)
        factor = ball.inertia.value
        r = prior.ball_radius
        thinnest = 1e-4  # m: the thinnest shell written
        thin = inertia_factor(prior.replace(ball="hollow", shell_thickness=thinnest))
        if factor <= 0.4:
            changes["ball"] = "solid"
            if factor < 0.4 - 1e-3:
                notes.append(f"inertia factor {factor:.4g} is below a solid ball's 0.4: written as a solid ball")
        elif factor >= thin:
            changes.update(ball="hollow", shell_thickness=thinnest)
            notes.append(f"inertia factor {factor:.4g} is above the thinnest shell's {thin:.4g}: written as that")
        else:
            thickness = _shell_for(factor, r)
            changes.update(ball="hollow", shell_thickness=thickness)
            notes.append(f"inertia factor {factor:.4g} written as a hollow ball with a {thickness * 1e3:.3g} mm shell "
                         f"(MazeConfig has no inertia field; the ball's mass, which the motion does not depend on, "
                         "follows the shell)")  # fmt: skip
    return prior.replace(**changes), notes


def load_config(path: str | Path) -> MazeConfig:
    """The MazeConfig of a TOML file written by ``write_config`` (or by hand, with any of its fields)."""
    from coplay.core.config import config_from_dict
    from coplay.core.files import read_text

    data = read_text(Path(path), "maze config", tomllib.loads, corrupt=(tomllib.TOMLDecodeError,),
                     problem="not valid TOML", error=FitError)  # fmt: skip
    try:
        return config_from_dict(data, str(path))
    except ConfigError as error:
        raise FitError(str(error)) from None


def write_config(path: str | Path, result: FitResult) -> Path:
    """Write ``result.config`` as TOML, headed by the fit's estimates."""
    stamp = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    header = [f"MazeConfig fitted by coplay fit-sim ({stamp}) from {len(result.trials)} trials of:",
              *(f"  {r}" for r in result.recordings), "Estimates (95% intervals):",
              *(f"  {e.describe()}" for e in result.estimates), *(f"note: {n}" for n in result.notes), ""]  # fmt: skip
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_atomic(path, config_toml(result.config, header))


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


# -- the whole fit -------------------------------------------------------------------------------------------------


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
