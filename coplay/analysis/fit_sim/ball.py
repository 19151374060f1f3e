"""The ball fit: the trials replayed in MuJoCo one frame ahead (``_BallReplay``), the ball's friction and inertia
fitted to the measured positions (``fit_ball``), and the config that holds both fits (``fitted_config``)."""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from coplay.analysis.fit_sim.drive import DriveFit, drive_limits, replay_drive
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
from coplay.core.config import MazeConfig
from coplay.physics.tray import PHI, PHI_DOT, THETA, THETA_DOT, X, Y

if TYPE_CHECKING:
    import mujoco

# Box bounds of the ball fit (SI units).
SLIDING_BOUNDS = (0.02, 3.0)
ROLLING_BOUNDS = (0.0, 5e-3)  # m: MuJoCo's rolling friction is a lever arm
INERTIA_BOUNDS = (0.2, 1.0)  # I / (m r^2): 0.4 solid sphere, 2/3 thin shell
# The ball fit's parameters in units of these: each is then of order one, for the solver and its differences.
BALL_SCALES = np.array([0.5, 5e-4, 0.6])
# Central differences of the ball's cost over 10% of those units: a wall contact that starts a step sooner or
# later makes the cost jump a little wherever it happens, and a smaller step reads those jumps as slopes.
BALL_STEP = 0.1
SOFT = 2.0  # robust standard deviations: the ball's norm is quadratic within, linear beyond
# The ball's observer (position reset to the measurement, the velocity corrected by the frame's error over the
# frame): it keeps the prediction one frame long whatever the parameters, and was stable on every recording tried.
OBSERVER_POSITION, OBSERVER_VELOCITY = 1.0, 1.0


@dataclass(frozen=True)
class BallFit:
    sliding: Estimate
    rolling: Estimate
    inertia: Estimate
    rms: float  # m, over the frames kept
    prior_rms: float  # m: the recordings' own config's one-frame prediction error on those frames, for comparison
    iterations: int
    left_out: int = 0  # frames left out as outliers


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
