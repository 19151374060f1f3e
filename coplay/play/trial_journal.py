"""The journal of a trial in progress: its frames, one JSON line each, written as they are played.

A durable ``Recorder`` buffers a trial in memory and writes its Parquet file when the trial ends. A process killed
mid-trial (SIGKILL, an out-of-memory kill, a ``coplay serve`` worker that died) would lose those frames; the
journal beside the recording keeps them. Each line is written with one ``write`` call, so it is in the operating
system's hands, and survives the process, as soon as the frame is recorded. A resumed recorder turns a journal
left behind into a trial file marked cut short (``Recorder(append=True)``) and removes it; a trial that ends
normally removes its journal after its file is in place.

The first line is the trial's header (its summary so far and who sat where); each later line is one frame: its
numeric cells in ``SCHEMA``'s order, its truncation reason, its timing and inputs, and the state after it. A last
line cut off mid-write (the process died inside ``write``) is dropped; any other bad line is an error.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from coplay.core.errors import FileError

JOURNAL = re.compile(r"^trial_(\d{5})\.journal$")


def journal_file(index: int) -> str:
    return f"trial_{index:05d}.journal"


class JournalError(FileError):
    """A journal that cannot be read back."""


class TrialJournal:
    """The open journal of one trial: ``frame()`` for each frame, then ``remove()`` once its file is written."""

    def __init__(self, path: Path, header: Mapping[str, Any]) -> None:
        self.path = path
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND, 0o644)
        self._write(header)

    def _write(self, item: Any) -> None:
        line = (json.dumps(item, separators=(",", ":")) + "\n").encode()  # NaN as JSON's NaN: an unknown intent
        while line:
            line = line[os.write(self._fd, line) :]

    def frame(self, cells: list[Any], reason: str | None, timing: Any, inputs: Any, final_state: list[float]) -> None:
        self._write([cells, reason, timing, inputs, final_state])

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def remove(self) -> None:
        self.close()
        self.path.unlink(missing_ok=True)


@dataclass
class JournalledTrial:
    """What a journal left behind holds: the header, and the frames in the order they were played."""

    path: Path
    header: dict[str, Any]
    frames: list[list[Any]]


def read_journal(path: Path) -> JournalledTrial | None:
    """The trial in the journal ``path``, its last line dropped if the process died while writing it; None when
    not even the header was written whole (the process died as the trial began: no frame of it was played)."""
    complete = path.read_bytes().split(b"\n")[:-1]  # what follows the last newline is a line cut off mid-write
    if not complete:
        return None
    try:
        header, *frames = [json.loads(line) for line in complete]
    except ValueError as error:
        raise JournalError(f"{path}: not a trial journal ({error})") from None
    if not isinstance(header, dict) or not isinstance(header.get("index"), int):
        raise JournalError(f"{path}: its first line is not a trial's header")
    if any(not isinstance(f, list) or len(f) != 5 for f in frames):
        raise JournalError(f"{path}: a frame line is not [cells, reason, timing, inputs, final_state]")
    return JournalledTrial(path, header, frames)


def journals(directory: Path) -> list[Path]:
    """The journals left in a recording's folder, by trial index."""
    if not directory.is_dir():
        return []
    return sorted(p for p in directory.iterdir() if JOURNAL.match(p.name))
