"""One recording format for every session, simulated or in the lab.

A session is a directory::

    manifest.json          format, versions, MazeConfig, who sat where, participant, notes
    trial_00000.parquet    one row per control frame of trial 0, its summary in the file's metadata
    trial_00001.parquet    ...

The manifest is written once, when the session starts (replaced whole when a
session is resumed). Each trial is buffered in memory while it runs and
written when it ends, to a temporary name that is renamed into place, so every
trial file that exists is complete. A trial cut short by an error is still
written, marked incomplete, so nothing recorded is lost. A durable recorder
(a live session's) also journals each frame as it is played
(``coplay.play.trial_journal``): a process killed mid-trial leaves its frames
behind, and the recorder that resumes the session writes them as a trial
marked cut short. Each trial file
carries its own summary (score, success, start, seed, final state), so there
is no second list to keep in step with the files.

``load(path)`` checks everything it reads and raises ``RecordingError`` naming
the file and the problem.
"""

from __future__ import annotations

import datetime
import json
import math
import re
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from coplay.core.config import MazeConfig, config_from_dict, config_to_dict, jsonable
from coplay.core.errors import FileError
from coplay.core.files import error_detail, read_file, read_text, write_atomic
from coplay.env import SEATS
from coplay.physics.tray import STATE_NAMES
from coplay.play.trial_journal import JournalError, JournalledTrial, TrialJournal, journal_file, journals, read_journal

FORMAT = "coplay-recording"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
_TRIAL_FILE = re.compile(r"^trial_(\d{5})\.parquet$")

# Actions are float32 as partners give them; intents and rates keep float64, so a
# closed-loop replay computes exactly what the person's law computed.
_NUMERIC = [
    pa.field("trial", pa.int32()),
    pa.field("frame", pa.int32()),
    pa.field("wall_time", pa.float64()),  # s since the epoch, when the frame's step returned
    *(pa.field(name, pa.float32()) for name in STATE_NAMES),  # what both seats saw before acting
    *(pa.field(f"action_{seat}", pa.float32()) for seat in SEATS),  # as given, before clipping
    *(pa.field(f"intent_{seat}", pa.float64()) for seat in SEATS),  # rad; NaN where unknown
    *(pa.field(f"applied_rate_{seat}", pa.float64()) for seat in SEATS),  # rad/s the tray carried out
    pa.field("reward", pa.float32()),
    pa.field("terminated", pa.bool_()),
    pa.field("truncated", pa.bool_()),
]
# The numeric columns grouped by type: a trial converts each group in one call.
_KIND_GROUPS: dict[np.dtype, list[int]] = {}
for _column, _field in enumerate(_NUMERIC):
    _KIND_GROUPS.setdefault(np.dtype(_field.type.to_pandas_dtype()), []).append(_column)
SCHEMA = pa.schema([*_NUMERIC, pa.field("truncation_reason", pa.string())])
# Every trial file carries these, and its summary as JSON under "coplay.trial".
FORMAT_TAGS = {"coplay.format": FORMAT, "coplay.format_version": str(FORMAT_VERSION)}
COLUMNS = SCHEMA.names


# The rows of a trial summary's "frame_timing" (a real-time frame) and "frame_inputs" (per seat, a live person's
# input: coplay.play.partner.InputInfo; times in s since the epoch, None where the page had sent nothing yet).
TIMING_COLUMNS = ("frame", "latency_ms", "late_ms")
INPUT_COLUMNS = ("frame", "device", "event_time", "arrival", "applied", "held", "seq", "clock_offset")

# The error of a trial written from the journal a killed process left behind.
JOURNAL_ERROR = "cut short: the process recording it ended mid-trial (its frames recovered from the trial's journal)"
# What every trial file's summary must say.
_SUMMARY_KEYS = ("index", "frames", "complete", "score", "success", "start_corner", "seed", "run_trial")


def played_key(entry: dict[str, Any]) -> tuple[Any, Any, Any]:
    """What makes a recorded trial the same trial when a resumed run plays it again: its seed, run trial and step."""
    return entry.get("seed"), entry.get("run_trial"), entry.get("step")


class RecordingError(FileError):
    """A recording that cannot be read (missing, corrupt, truncated, foreign or too new) or written to."""


def trial_file(index: int) -> str:
    return f"trial_{index:05d}.parquet"


# -- writing ---------------------------------------------------------------------------


class Recorder:
    """Writes a session: the manifest at once, then one Parquet file per trial as each ends.

    ``partners`` are described in the manifest through their ``describe()``.
    An existing session directory is only written to with ``append=True`` (a
    resumed session), and only with the same config. Renaming finished files
    into place already survives a killed process; ``durable=True`` also
    fsyncs each file, so that a power cut keeps them (a lab session wants
    this; it costs a few ms a trial), and journals the trial in progress, so
    that a killed process loses none of its frames: ``append=True`` writes a
    journal left behind as a trial cut short.
    """

    def __init__(
        self,
        directory: str | Path,
        *,
        config: MazeConfig,
        partners: Mapping[str, Any],
        participant: str | None = None,
        notes: str = "",
        append: bool = False,
        durable: bool = False,
    ) -> None:
        from coplay.core.version import __version__

        self.directory = Path(directory)
        self.durable = durable
        self._values: list[float] | None = None  # the trial's numeric cells, row after row
        self._reasons: list[str | None] = []
        self._summary: dict[str, Any] = {}
        self._journal: TrialJournal | None = None
        self._seats_json = ""
        now = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
        if self.directory.exists() and not self.directory.is_dir():
            raise RecordingError(f"{self.directory}: a file, not a folder to record a session into")
        if (self.directory / MANIFEST).exists():
            if not append:
                raise RecordingError(f"{self.directory} already holds a recording; pass append=True to add to it")
            existing = summaries(self.directory)
            if existing.config != config:
                raise RecordingError(f"{self.directory} was recorded with another MazeConfig; cannot append")
            if journals(self.directory):
                self._recover_journals()
                existing = summaries(self.directory)
            self.manifest = existing.manifest
            self.manifest.setdefault("resumed", []).append(
                {"started": now, "participant": participant, "notes": notes, "seats": self.seats(partners)}
            )
            self._next = max((t.index for t in existing.trials), default=-1) + 1
            # A trial cut short may be played again (a lab session resumed after a crash): it stays recorded.
            self._played = {played_key(t.entry) for t in existing.trials if t.complete}
        else:
            self.directory.mkdir(parents=True, exist_ok=True)
            self.manifest = {
                "format": FORMAT,
                "format_version": FORMAT_VERSION,
                "coplay_version": __version__,
                "started": now,
                "participant": participant,
                "notes": notes,
                "config": config_to_dict(config),
                "seats": self.seats(partners),
            }
            self._next = 0
            self._played = set()
        self._seats = self.seats(partners)
        self._seats_json = json.dumps(self._seats)  # the same in every trial file of this run
        # A resumed session is noted in the manifest when its first trial is accepted.
        self._manifest_pending = append and (self.directory / MANIFEST).exists()
        if not self._manifest_pending:
            self._write_manifest()

    def _write_manifest(self) -> None:
        text = json.dumps(self.manifest, indent=2, allow_nan=False)
        write_atomic(self.directory / MANIFEST, text, durable=self.durable)

    @staticmethod
    def seats(partners: Mapping[str, Any]) -> dict[str, Any]:
        """Who sits where, as the manifest and every trial file record it."""
        return {seat: jsonable(_describe(partners[seat])) for seat in SEATS if seat in partners}

    @property
    def next_index(self) -> int:
        """The index the next trial will get in this session."""
        return self._next

    def begin_trial(
        self, *, seed: int | None, run_trial: int, start_corner: int | None, step: int | None = None
    ) -> int:
        """Start buffering a trial; returns its index in the session.

        ``seed`` and ``run_trial`` say how to play it again: the seed of the
        ``run_trials`` call and the trial's place in it; ``step`` tells apart
        the steps of a protocol that replay the same seeds (its tests).
        """
        if self._values is not None:
            raise RuntimeError("begin_trial called while a trial is being recorded")
        key = (seed, run_trial, step)
        if seed is not None and key in self._played:
            where = f"trial {run_trial} of a run with seed {seed}" + ("" if step is None else f" in step {step}")
            raise RecordingError(
                f"{self.directory} already holds {where}: playing it again would record the same trial twice; "
                "resume with another seed"
            )
        self._played.add(key)
        if self._manifest_pending:
            self._write_manifest()
            self._manifest_pending = False
        self._values, self._reasons = [], []
        self._summary = {
            "index": self._next,
            "seed": seed,
            "run_trial": run_trial,
            "step": step,
            "start_corner": start_corner,
        }
        self._next += 1
        if self.durable:
            header = {**self._summary, "seats": self._seats}
            self._journal = TrialJournal(self.directory / journal_file(self._summary["index"]), header)
        return self._summary["index"]

    def allow_replay(self, replayed: Callable[[int | None, int, int | None], bool]) -> None:
        """Let the trials for which ``replayed(seed, run_trial, step)`` holds be played again.

        A resumed session replays what its last checkpoint had not seen; the
        trials already recorded from there stay in the recording, and the new
        ones are added after them.
        """
        self._played = {key for key in self._played if not replayed(*key)}

    def record_frame(
        self,
        frame: int,
        observation: np.ndarray,
        actions: Mapping[str, np.ndarray],
        intents: Mapping[str, float | None],
        applied_rates: Mapping[str, float],
        reward: float,
        terminated: bool,
        truncated: bool,
        truncation_reason: str | None,
        next_observation: np.ndarray,
        timing: Mapping[str, float] | None = None,
        inputs: Mapping[str, Mapping[str, Any]] | None = None,
    ) -> None:
        """Buffer one frame (one row, in the column order of ``SCHEMA``).

        ``timing`` (a real-time frame's ``latency_ms`` and ``late_ms``) and ``inputs`` (per seat, how a live
        person's intent arrived: ``coplay.play.partner.InputInfo``) go into the trial's summary, as ``frame_timing``
        and ``frame_inputs``: rows of ``TIMING_COLUMNS`` and ``INPUT_COLUMNS``.
        """
        if self._values is None:
            raise RuntimeError("record_frame called outside a trial: call begin_trial first")
        ix, iy = _intent(intents.get("tilt_x"), "tilt_x"), _intent(intents.get("tilt_y"), "tilt_y")
        cells = (
            self._summary["index"],
            frame,
            time.time(),
            *observation.tolist(),
            float(actions["tilt_x"][0]),
            float(actions["tilt_y"][0]),
            ix,
            iy,
            applied_rates["tilt_x"],
            applied_rates["tilt_y"],
            reward,
            terminated,
            truncated,
        )
        timing_row = None if timing is None else [frame, timing["latency_ms"], timing["late_ms"]]
        input_rows = {seat: [frame, *(given.get(name) for name in INPUT_COLUMNS[1:])]
                      for seat, given in (inputs or {}).items()}  # fmt: skip
        self._add_frame(self._summary, cells, truncation_reason, timing_row, input_rows, next_observation)
        if self._journal is not None:
            self._journal.frame(list(cells), truncation_reason, timing_row, input_rows, next_observation.tolist())

    def _add_frame(self, entry: dict[str, Any], cells: Any, reason: str | None, timing_row: list[Any] | None,
                   input_rows: Mapping[str, list[Any]], final_state: np.ndarray) -> None:  # fmt: skip
        assert self._values is not None
        self._values.extend(cells)
        self._reasons.append(reason)
        entry["final_state"] = final_state
        if timing_row is not None:  # a real-time frame's latency and lateness, kept in the trial's summary
            entry.setdefault("frame_timing", []).append(timing_row)
        for seat, row in input_rows.items():
            entry.setdefault("frame_inputs", {}).setdefault(seat, []).append(row)

    def _recover_journals(self) -> None:
        """Write each journal a killed process left as its trial, marked cut short, and remove the journal."""
        for path in journals(self.directory):
            try:
                trial = read_journal(path)
            except JournalError as error:
                raise RecordingError(str(error)) from None
            if trial is not None and not (self.directory / trial_file(trial.header["index"])).exists():
                self._write_journalled(trial)
            path.unlink()

    def _write_journalled(self, trial: JournalledTrial) -> None:
        entry = {key: value for key, value in trial.header.items() if key != "seats"}
        self._values, self._reasons = [], []
        for cells, reason, timing_row, input_rows, final_state in trial.frames:
            self._add_frame(entry, cells, reason, timing_row, input_rows, np.asarray(final_state, dtype=np.float32))
        seats = self._seats_json
        self._seats_json = json.dumps(trial.header.get("seats", {}))  # who sat there then
        self._summary = entry
        try:
            self.end_trial({}, complete=False, error=JOURNAL_ERROR)
        finally:
            self._seats_json = seats

    def end_trial(self, summary: Mapping[str, Any], *, complete: bool = True, error: str | None = None) -> Path:
        """Write the buffered trial. ``summary`` gives score and success; ``complete=False`` marks a cut-short trial."""
        if self._values is None:
            raise RuntimeError("end_trial called outside a trial")
        values, reasons, entry = self._values, self._reasons, self._summary
        self._values = None
        frames = len(reasons)
        block = np.array(values, dtype=np.float64).reshape(frames, len(_NUMERIC))
        columns: list[pa.Array | None] = [None] * len(_NUMERIC)
        for kind, group in _KIND_GROUPS.items():
            # A group's columns back to back in one Arrow array, each column a slice of it: one
            # conversion per type instead of one per column, and slicing copies nothing.
            cells = pa.array(np.ascontiguousarray(block[:, group].T, dtype=kind).ravel())
            for place, column in enumerate(group):
                columns[column] = cells.slice(place * frames, frames)
        # Most frames end no trial: a column without any reason is made without reading one.
        no_reason = reasons.count(None) == frames
        columns.append(pa.nulls(frames, pa.string()) if no_reason else pa.array(reasons, type=pa.string()))
        final = entry.pop("final_state", None)
        entry.update(
            {
                "frames": frames,
                "complete": complete,
                "error": error,
                "score": summary.get("score"),
                "success": summary.get("success"),
                # A lab trial's safety events (limits cut, tracking lost, stops), with their times.
                "safety_events": jsonable(summary.get("safety_events", [])),
                "final_state": None if final is None else final.tolist(),
            }
        )
        # The seats go in as the JSON made once, spliced in before the closing brace.
        summary_json = json.dumps(jsonable(entry))[:-1] + f', "seats": {self._seats_json}}}'
        metadata = {**FORMAT_TAGS, "coplay.trial": summary_json}
        table = pa.Table.from_arrays(columns, schema=SCHEMA.with_metadata(metadata))
        # Serialised in memory, then written with one call: pyarrow's own file
        # handling costs more than the encoding for files this small.
        sink = pa.BufferOutputStream()
        pq.write_table(table, sink, compression="none", write_statistics=False, use_dictionary=False)
        data = sink.getvalue()
        path = self.directory / trial_file(entry["index"])
        write_atomic(path, data, durable=self.durable)
        if self._journal is not None:  # the trial's file is in place: its journal is not needed
            self._journal.remove()
            self._journal = None
        return path


def _describe(partner: Any) -> dict[str, Any]:
    """The partner's ``describe()``, or its class and name for a partner without that hook."""
    hook = getattr(partner, "describe", None)
    return hook() if callable(hook) else {"kind": type(partner).__name__, "name": getattr(partner, "name", "")}


def _intent(value: Any, seat: str) -> float:
    """An intent as a float (NaN when unknown), or a ValueError naming the seat."""
    if type(value) is float:  # the usual case, every frame: no conversion to try
        return value
    if value is None:
        return math.nan
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"the partner in {seat} gave an intent that is not a number: {value!r}") from None


# -- reading ---------------------------------------------------------------------------


@dataclass
class Trial:
    """One recorded trial: its summary and its frames as a pyarrow Table."""

    index: int
    table: pa.Table
    entry: dict[str, Any]

    @property
    def complete(self) -> bool:
        return bool(self.entry.get("complete", True))

    def to_pandas(self) -> Any:
        return self.table.to_pandas()

    def frame_timing(self) -> list[dict[str, float]]:
        """A real-time trial's frames' timing, one dict of ``TIMING_COLUMNS`` per frame (empty for a simulated one)."""
        return [dict(zip(TIMING_COLUMNS, row, strict=True)) for row in self.entry.get("frame_timing", [])]

    def frame_inputs(self, seat: str) -> list[dict[str, Any]]:
        """How a live person's intents reached each frame in ``seat``: one dict of ``INPUT_COLUMNS`` per frame."""
        return [dict(zip(INPUT_COLUMNS, row, strict=True)) for row in self.entry.get("frame_inputs", {}).get(seat, [])]

    def states(self) -> np.ndarray:
        """The state before every frame, and after the last: (frames + 1, 8)."""
        before = np.stack([self.table.column(n).to_numpy() for n in STATE_NAMES], axis=1)
        final = self.entry.get("final_state")
        return before if final is None else np.vstack([before, np.asarray(final, dtype=before.dtype)])


@dataclass
class Recording:
    """A loaded session. ``frames()`` gives every trial's rows as one pandas DataFrame."""

    path: Path
    manifest: dict[str, Any]
    config: MazeConfig
    trials: list[Trial]
    partial_files: list[Path] = field(default_factory=list)

    @property
    def seats(self) -> dict[str, Any]:
        return self.manifest.get("seats", {})

    def table(self) -> pa.Table:
        return pa.concat_tables([t.table for t in self.trials]) if self.trials else SCHEMA.empty_table()

    def frames(self) -> Any:
        return self.table().to_pandas()


def _read_manifest(path: Path, given: Path) -> dict[str, Any]:
    """The manifest of the recording in folder ``path`` (``given`` is what the caller named: it or a file in it)."""
    file = path / MANIFEST
    if not file.exists():
        if given != path:
            raise RecordingError(f"{given}: a file, and its folder has no {MANIFEST}; not a coplay recording")
        if not path.exists():
            raise RecordingError(f"{path}: no such folder, so no {MANIFEST}; not a coplay recording")
        raise RecordingError(f"{path}: no {MANIFEST}; not a coplay recording")
    manifest = read_text(file, "recording manifest", json.loads, corrupt=(json.JSONDecodeError,),
                         problem="not valid JSON", error=RecordingError)  # fmt: skip
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        found = manifest.get("format") if isinstance(manifest, dict) else type(manifest).__name__
        raise RecordingError(f"{file}: not a coplay recording manifest (format {found!r})")
    version = manifest.get("format_version")
    if not isinstance(version, int) or not 1 <= version <= FORMAT_VERSION:
        raise RecordingError(
            f"{file}: recording format version {version!r}; this coplay reads versions 1 to {FORMAT_VERSION}"
        )
    if not isinstance(manifest.get("config"), dict):
        raise RecordingError(f"{file}: the manifest has no 'config' table")
    return manifest


def _entry(file: Path, metadata: Mapping[bytes, bytes]) -> dict[str, Any]:
    """A trial file's summary, from its Parquet metadata, checked."""
    if metadata.get(b"coplay.format") != FORMAT.encode():
        raise RecordingError(f"{file}: a Parquet file, but not a coplay trial (no coplay format tag)")
    try:
        version = int(metadata.get(b"coplay.format_version", b"0"))
        entry = json.loads(metadata[b"coplay.trial"])
    except (KeyError, ValueError) as error:
        raise RecordingError(f"{file}: its coplay metadata is damaged ({error_detail(error)})") from None
    lacking = [k for k in _SUMMARY_KEYS if not isinstance(entry, dict) or k not in entry]
    if lacking:
        raise RecordingError(f"{file}: its trial summary lacks {lacking}")
    if not 1 <= version <= FORMAT_VERSION:
        raise RecordingError(
            f"{file}: trial format version {version}; this coplay reads versions 1 to {FORMAT_VERSION}"
        )
    return entry


def _read_trial(file: Path) -> tuple[pa.Table, dict[str, Any]]:
    table = read_file(file, "trial file", lambda data: pq.read_table(pa.BufferReader(data)),
                      corrupt=(pa.ArrowException, OSError), problem="corrupt or truncated Parquet file",
                      error=RecordingError)  # fmt: skip
    entry = _entry(file, table.schema.metadata or {})
    missing = [name for name in COLUMNS if name not in table.column_names]
    if missing:
        raise RecordingError(f"{file}: missing column(s) {missing}")
    wrong = [f.name for f in SCHEMA if not table.schema.field(f.name).type.equals(f.type)]
    if wrong:
        raise RecordingError(f"{file}: column(s) {wrong} have the wrong type")
    if table.num_rows != entry.get("frames"):
        raise RecordingError(f"{file}: holds {table.num_rows} frames but says {entry.get('frames')}")
    return table.select(COLUMNS), entry


@dataclass
class TrialEntry:
    """A recorded trial's summary without its frames (``summaries``)."""

    index: int
    entry: dict[str, Any]

    @property
    def complete(self) -> bool:
        return bool(self.entry.get("complete", True))


@dataclass
class Summaries:
    """A recording's manifest, config and each trial's summary, read from the trial files' footers alone."""

    path: Path
    manifest: dict[str, Any]
    config: MazeConfig
    trials: list[TrialEntry]


def summaries(path: str | Path) -> Summaries:
    """What a resumed session needs of its recording: which trials are recorded, and how (their summaries).

    Only each trial file's footer is read, never its frames: a server taking over many long sessions at once
    (``coplay serve --workers``) would otherwise hold every frame of them in its memory's high-water mark.
    """
    given = Path(path)
    path = given.parent if given.is_file() else given
    manifest, config = _manifest_and_config(path, given)
    trials = []
    for file in sorted(path.iterdir()):
        match = _TRIAL_FILE.match(file.name)
        if match:
            try:
                metadata = pq.read_schema(file).metadata or {}
            except (pa.ArrowException, OSError) as error:
                raise RecordingError(f"{file}: corrupt or truncated Parquet file ({error_detail(error)})") from None
            entry = _entry(file, metadata)
            if entry.get("index") != int(match.group(1)):
                raise RecordingError(f"{file}: says it is trial {entry.get('index')}")
            trials.append(TrialEntry(int(match.group(1)), entry))
    return Summaries(path, manifest, config, trials)


def _manifest_and_config(path: Path, given: Path) -> tuple[dict[str, Any], MazeConfig]:
    manifest = _read_manifest(path, given)
    try:
        return manifest, config_from_dict(manifest["config"])
    except (TypeError, ValueError) as error:
        raise RecordingError(f"{path / MANIFEST}: its MazeConfig is invalid ({error_detail(error)})") from None


def load(path: str | Path) -> Recording:
    """Read and check a session directory (or any file inside it)."""
    given = Path(path)
    path = given.parent if given.is_file() else given
    manifest, config = _manifest_and_config(path, given)
    trials = []
    for file in sorted(path.iterdir()):
        match = _TRIAL_FILE.match(file.name)
        if match:
            table, entry = _read_trial(file)
            if entry.get("index") != int(match.group(1)):
                raise RecordingError(f"{file}: says it is trial {entry.get('index')}")
            trials.append(Trial(int(match.group(1)), table, entry))
    partial = sorted(p for p in path.iterdir() if p.name.endswith(".parquet.tmp"))
    if partial:
        warnings.warn(f"{path}: ignoring partly written trial file(s) {[p.name for p in partial]}", stacklevel=2)
    partial += journals(path)  # a trial in progress, or one a killed process left: a resumed recorder writes it
    return Recording(path, manifest, config, trials, partial)
