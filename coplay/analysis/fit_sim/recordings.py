"""Reading the recordings for fit-sim: each usable trial's commands, states and latencies (``trials_of``), and the
one maze that recordings fitted together must share (``_check_same_physics``)."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from coplay.core.config import MazeConfig
from coplay.core.errors import CoplayError
from coplay.physics.tray import STATE_NAMES

if TYPE_CHECKING:
    from coplay.play.recording import Recording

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


class FitError(CoplayError, ValueError):
    """Recordings that cannot be fitted: a needed column missing or not finite, no usable trial, no frame timing."""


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
