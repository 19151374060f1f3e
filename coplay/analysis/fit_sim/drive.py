"""The drive fit: the tray's servo replayed in closed form (``replay_drive``), and its response time and delay
fitted to the recorded tray motion (``fit_drive``), with the measured mocap latency (``_latency``)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from coplay.analysis.fit_sim.estimates import (
    OUTLIER,
    Estimate,
    Progress,
    _covariance,
    _estimate,
    _frame_clusters,
    _least_squares,
)
from coplay.analysis.fit_sim.recordings import TrialData
from coplay.core.config import MazeConfig, TrayLimits
from coplay.physics.drive import lag, servo_decay
from coplay.physics.limits import safe_rate
from coplay.physics.tray import PHI, PHI_DOT, THETA, THETA_DOT

# Box bounds of the drive fit (SI units). The delay's upper bound leaves room above the paper's 300 ms worst case.
RESPONSE_TIME_BOUNDS = (1e-3, 1.0)  # s
DELAY_BOUNDS = (0.0, 0.6)  # s
DRIVE_STEP = 5e-4  # s: the drive's cost is smooth but for kinks at whole steps of delay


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
    and the angle moves by h j u + (v - u) tau (1 - a^j): ``coplay.physics.drive.lag``. The filtered rate y
    (y += (1 - b)(v - y) each step, b = filt / (filt + h)) is
    b^j y + u (1 - b^j) + (v - u)(1 - b) a (b^j - a^j) / (b - a).
    """
    n, h = config.steps_per_frame, config.timestep
    late, early = divmod(delay_steps, n)
    limits = drive_limits(config.limits, tau)
    a = servo_decay(1, tau, h)
    # The estimator's low-pass (StateEstimator's), a measurement filter of the rate, not the drive: kept here.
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
            aj, bj = servo_decay(steps, tau, h), b**steps
            y = bj * y + u * (1.0 - bj) + (v - u) * (1.0 - b) * a * (bj - aj) / (b - a)
            th, v = lag(th, v, u, h * steps, tau, aj)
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
    a, b = servo_decay(1, tau, h), filt / (filt + h)  # b: the estimator's low-pass, as in _segments
    if abs(b - a) < 1e-9:
        b = a - 1e-9
    i = np.clip(np.searchsorted(seg.start, at, side="right") - 1, 0, len(seg.start) - 1)
    j = np.maximum(at - seg.start[i], 0.0)
    u, v = seg.command[i], seg.rate[i]
    aj, bj = servo_decay(j, tau, h), b**j
    angle, rate = lag(seg.angle[i], v, u, h * j, tau, aj)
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
