"""The lab's sound cues: three beeps before a trial, one at its end (``docs/spec.md#item-4``, co-learning).

``Bell`` rings the terminal bell (the default: it needs nothing), ``WavCue``
plays a generated beep through a WAV player (``aplay``, ``paplay`` or
``afplay``, whichever is on the PATH), ``Silent`` is for tests and dry runs.
A cue is pluggable: anything with ``countdown()`` and ``end()``. The gap between
beeps, a beep's length and a player's timeout are ``LabTiming``'s (``cue_gap``,
``beep_duration``, ``player_timeout``).
"""

from __future__ import annotations

import math
import shutil
import struct
import subprocess
import sys
import tempfile
import time
import wave
from collections.abc import Callable
from pathlib import Path

from coplay.clock.timing import COUNTDOWN_BEEPS, DEFAULT_TIMING, LabTiming

PLAYERS = ("aplay", "paplay", "afplay")


class Silent:
    def __init__(self) -> None:
        self.log: list[str] = []

    def countdown(self) -> None:
        self.log.append("countdown")

    def end(self) -> None:
        self.log.append("end")


class Bell:
    """The terminal bell: three rings a ``gap`` apart (s), then the trial; one ring at its end."""

    def __init__(self, gap: float = DEFAULT_TIMING.cue_gap, sleep: Callable[[float], None] = time.sleep) -> None:
        self.gap, self.sleep = gap, sleep

    def _ring(self) -> None:
        sys.stderr.write("\a")
        sys.stderr.flush()

    def countdown(self) -> None:
        for _ in range(COUNTDOWN_BEEPS):
            self._ring()
            self.sleep(self.gap)

    def end(self) -> None:
        self._ring()


def beep_wav(
    path: str | Path, *, frequency: float = 880.0, duration: float = DEFAULT_TIMING.beep_duration, rate: int = 16000
) -> Path:
    """A short sine beep (``frequency`` Hz for ``duration`` s) as a 16-bit mono WAV file."""
    samples = (int(12000 * math.sin(2 * math.pi * frequency * k / rate)) for k in range(int(rate * duration)))
    frames = b"".join(struct.pack("<h", sample) for sample in samples)
    with wave.open(str(path), "wb") as out:
        out.setnchannels(1)
        out.setsampwidth(2)
        out.setframerate(rate)
        out.writeframes(frames)
    return Path(path)


class WavCue(Bell):
    """The beeps through a WAV player; ValueError naming the players looked for when none is installed."""

    def __init__(
        self,
        gap: float = DEFAULT_TIMING.cue_gap,
        player: str | None = None,
        sleep: Callable[[float], None] = time.sleep,
        *,
        timing: LabTiming = DEFAULT_TIMING,
    ) -> None:
        super().__init__(gap, sleep)
        self.player_timeout = timing.player_timeout
        found = [p for p in ((player,) if player else PLAYERS) if shutil.which(p)]
        if not found:
            raise ValueError(f"no WAV player found (looked for {', '.join((player,) if player else PLAYERS)})")
        self.player = found[0]
        self._folder = tempfile.TemporaryDirectory(prefix="coplay-cue-")
        self.wav = beep_wav(Path(self._folder.name) / "beep.wav", duration=timing.beep_duration)

    def _ring(self) -> None:
        subprocess.run([self.player, str(self.wav)], check=False, capture_output=True, timeout=self.player_timeout)


def make_cue(kind: str, timing: LabTiming = DEFAULT_TIMING) -> Silent | Bell | WavCue:
    """The cue of a session's ``[cue] kind``: "bell", "wav" or "none"."""
    if kind == "bell":
        return Bell(timing.cue_gap)
    if kind == "wav":
        return WavCue(timing.cue_gap, timing=timing)
    if kind == "none":
        return Silent()
    raise ValueError(f"cue must be 'bell', 'wav' or 'none', got {kind!r}")
