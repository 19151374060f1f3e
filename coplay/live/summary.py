"""Where a live session stands after each trial: one summary that the lab and the web app print, send and keep."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from coplay.core.files import write_atomic

SUMMARY_FILE = "session.json"
COUNTED = ("train", "play")  # the trials a person plays for real: a protocol's learning trials, or a fixed partner's


@dataclass(frozen=True)
class TrialSummary:
    """The session after its latest trial.

    Args:
        trial: the trial's number in the session, from 0.
        score: its score.
        success: whether the ball reached the goal.
        successes: successes among the counted trials so far (``COUNTED``: tests are left out).
        trials: counted trials so far.
        latency_ms: the mean of the trial's latencies (the robot's command latency in the lab, a page's input
            latency in ``coplay serve``); None without any.
        latency_max_ms: their largest; None without any.
        late_frames: control frames that ran late in the trial.
        tray: the tray's own timing figures (frames, overruns, jitter, ...), kept as they are.
    """

    trial: int
    score: int
    success: bool
    successes: int
    trials: int
    latency_ms: float | None
    latency_max_ms: float | None
    late_frames: int
    tray: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def after(
        cls,
        row: Mapping[str, Any],
        history: Sequence[Mapping[str, Any]],
        *,
        latencies_ms: Sequence[float] = (),
        late_frames: int = 0,
        tray: Mapping[str, Any] | None = None,
    ) -> TrialSummary:
        """The summary after the trial of history ``row``, from the session's ``history`` (``row`` included).

        Examples:
            >>> history = [{"trial": 0, "kind": "train", "score": 120, "success": True},
            ...            {"trial": 1, "kind": "test", "score": 0, "success": False}]
            >>> summary = TrialSummary.after(history[1], history, latencies_ms=[10.0, 30.0])
            >>> summary.line("latency")
            'trial 2: score 0, success 1/1, latency 20.0 ms (max 30.0), late frames 0'
        """
        counted = [r for r in history if r["kind"] in COUNTED]
        finite = [ms for ms in latencies_ms if math.isfinite(ms)]
        return cls(
            trial=int(row["trial"]), score=int(row["score"]), success=bool(row["success"]),
            successes=sum(bool(r["success"]) for r in counted), trials=len(counted),
            latency_ms=sum(finite) / len(finite) if finite else None,
            latency_max_ms=max(finite) if finite else None,
            late_frames=int(late_frames), tray=dict(tray or {}),
        )  # fmt: skip

    def line(self, latency: str) -> str:
        """The one line a terminal and a page show, with the latency named ``latency``."""
        if self.latency_ms is None or self.latency_max_ms is None:
            measured = "none measured"
        else:
            measured = f"{self.latency_ms:.1f} ms (max {self.latency_max_ms:.1f})"
        return (f"trial {self.trial + 1}: score {self.score}, success {self.successes}/{self.trials}, "
                f"{latency} {measured}, late frames {self.late_frames}")  # fmt: skip

    def to_dict(self) -> dict[str, Any]:
        """The summary as JSON-ready data, the tray's figures beside the others."""
        data = asdict(self)
        return {**data.pop("tray"), **data}

    def write(self, out: str | Path) -> Path:
        """Keep the summary as ``out/session.json``, atomically (a reader never sees half of it); returns the path.

        Raises:
            ValueError: a figure is not finite (strict JSON has no NaN).
        """
        return write_atomic(Path(out) / SUMMARY_FILE, json.dumps(self.to_dict(), indent=1, allow_nan=False))
