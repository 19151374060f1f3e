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

One module a job: ``recordings`` (``trials_of``: the trials as the fits use them), ``drive`` (``replay_drive``,
``fit_drive``), ``ball`` (``fit_ball``, ``fitted_config``), ``estimates`` (the solver both fits share and their
intervals), ``config_file`` (``write_config``, ``load_config``) and ``report`` (``fit_sim``, ``FitResult``,
``write_report``).
"""

from __future__ import annotations

from coplay.analysis.fit_sim.ball import BallFit, fit_ball, fitted_config, inertia_factor
from coplay.analysis.fit_sim.config_file import config_toml, load_config, write_config
from coplay.analysis.fit_sim.drive import DriveFit, fit_drive, replay_drive
from coplay.analysis.fit_sim.estimates import Estimate
from coplay.analysis.fit_sim.recordings import DriveInput, FitError, TrialData, trials_of
from coplay.analysis.fit_sim.report import FitResult, TrialResidual, fit_sim, write_report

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
