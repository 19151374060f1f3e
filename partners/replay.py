"""ReplayPartner: a recorded seat, played again next to any partner.

Open loop replays the recorded actions frame by frame: exact when everything
else is as it was. Closed loop replays the recorded intent (the handheld
tray's angle) through the P-law against the live tray angle, which is how the
person's hand would have moved the tray next to a different partner.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from coplay.core.errors import ConfigError
from coplay.env import check_seat
from coplay.play.partner import PartnerDescription, StepInfo
from coplay.play.recording import Recording, load
from partners.base import PartnerBase
from partners.waypoint import AXIS, p_law

MODES = ("closed-loop", "open-loop")


class ReplayPartner(PartnerBase):
    """Replays ``seat`` of a recording; each reset takes the next trial of ``trials`` (default: all, in order).

    When the trials run out it starts again from the first, and
    ``step_info()["replay_round"]`` counts how often it has. When the live
    trial outlasts the recorded one, it holds still (action 0) and says so in
    ``step_info()["replay_exhausted"]``. It plays only the seat it replays.

    Args:
        recording: the recording: its session folder (or any file in it), or a ``Recording`` already loaded.
        seat: the recorded seat to replay, ``"tilt_x"`` or ``"tilt_y"``; it can fill only that seat.
        mode: ``"closed-loop"`` replays the recorded intent (rad, the handheld tray's angle) through the P-law
            against the live tray angle; ``"open-loop"`` replays the recorded actions, frame by frame.
        trials: the recorded trials' indices to replay, in order (default: all of them, in order).
        gain: the P-law's gain k_p for closed-loop replay (default: each trial's recorded gain for that seat,
            else the recording's ``MazeConfig.human_gain``).

    Raises:
        ConfigError: an unknown seat or mode, trials the recording does not hold (or none), or, closed-loop, a
            trial with no recorded intent for the seat.
        FileError: a recording that cannot be read (``RecordingError``: missing, corrupt, inconsistent).
    """

    def __init__(
        self,
        recording: str | Path | Recording,
        seat: str,
        mode: str = "closed-loop",
        *,
        trials: Sequence[int] | None = None,
        gain: float | None = None,
    ) -> None:
        self.recording = recording if isinstance(recording, Recording) else load(recording)
        self.recorded_seat = check_seat(seat)
        if mode not in MODES:
            raise ConfigError(f"replay mode must be one of {MODES}, got {mode!r}")
        self.mode = mode
        by_index = {t.index: t for t in self.recording.trials}
        order = list(trials) if trials is not None else sorted(by_index)
        unknown = [i for i in order if i not in by_index]
        if unknown or not order:
            raise ConfigError(
                f"{self.recording.path}: no recorded trial(s) {unknown or order}; it has {sorted(by_index)}"
            )
        self._trials = [by_index[i] for i in order]
        column = f"{'intent' if mode == 'closed-loop' else 'action'}_{seat}"
        self._series = [t.table.column(column).to_numpy().astype(np.float64) for t in self._trials]
        if mode == "closed-loop":
            lacking = [t.index for t, s in zip(self._trials, self._series, strict=True) if len(s) and np.isnan(s).any()]
            if lacking:
                raise ConfigError(
                    f"{self.recording.path}: {seat} has no recorded intent in trial(s) {lacking}; "
                    "closed-loop replay needs one (replay it open-loop)"
                )
        # Each trial file says who sat where; a resumed session may have changed it.
        recorded = [t.entry.get("seats", self.recording.seats).get(seat, {}) for t in self._trials]
        default_gain = self.recording.config.human_gain
        self._gains = [gain or float((r.get("params") or {}).get("gain") or default_gain) for r in recorded]
        self.gain = self._gains[0]
        names = sorted({r.get("name", seat) for r in recorded})
        self.name = f"replay({', '.join(names)}, {mode})"
        self._next = 0
        self._round = 0
        self._current = -1
        self._frame = 0
        self.seat = seat
        self._info: StepInfo = {}

    @property
    def trial_index(self) -> int:
        """The recorded trial being replayed now."""
        return self._trials[self._current].index

    def reset(self, seat: str, *, seed: int | None = None) -> None:
        """Start the next of its trials (after the last, the first again) in ``seat``; ``seed`` is not used.

        Raises:
            ValueError: a seat other than the recorded one (``ConfigError`` for one that is not a seat at all).
        """
        if check_seat(seat) != self.recorded_seat:
            raise ValueError(f"this replays {self.recorded_seat} of {self.recording.path}; it cannot play {seat}")
        self.seat = seat
        if self._next == 0 and self._current >= 0:
            self._round += 1  # every chosen trial has been played: start again from the first
        self._current = self._next
        self._next = (self._next + 1) % len(self._trials)
        self.gain = self._gains[self._current]
        self._frame = 0
        self._info = {}

    def act(self, observation: np.ndarray) -> np.ndarray:
        """The recorded trial's next frame: its action (open loop), or its intent through the P-law (closed loop).

        Args:
            observation: the live observation [8]; closed loop reads the seat's tray angle (rad) from it.

        Returns:
            The action [1] (float32); 0 once the recorded trial has run out.

        Raises:
            RuntimeError: ``act`` before the first ``reset``.
        """
        if self._current < 0:
            raise RuntimeError("ReplayPartner.act before reset: reset it at the start of each trial")
        series, k = self._series[self._current], self._frame
        self._frame += 1
        replay: StepInfo = {"replay_trial": self.trial_index, "replay_frame": k, "replay_round": self._round}
        if k >= len(series):
            self._info = {**replay, "replay_exhausted": True, "intent": None}
            return np.zeros(1, dtype=np.float32)
        value = float(series[k])
        if self.mode == "open-loop":
            self._info = {**replay, "replay_exhausted": False, "intent": None}
            return np.array([value], dtype=np.float32)
        angle = float(observation[AXIS[self.seat].angle])
        self._info = {**replay, "replay_exhausted": False, "intent": value}
        return np.array([p_law(value, angle, self.gain)], dtype=np.float32)

    def step_info(self) -> StepInfo:
        return self._info

    def describe(self) -> PartnerDescription:
        return {
            "kind": "replay",
            "name": self.name,
            "params": {
                "recording": str(self.recording.path),
                "seat": self.recorded_seat,
                "mode": self.mode,
                "trials": [t.index for t in self._trials],
                "gain": self.gain,
            },
        }
