"""Reading a file a user named, and writing one so that a reader never sees half of it.

``write_atomic(path, data, durable=...)`` writes to a temporary name beside ``path`` and renames it over
``path``: a reader (or a resumed run after a crash) sees the old file or the new one, never a torn one. With
``durable`` the file and its folder are fsync'd first, so what was acknowledged survives a power cut.

``read_file(path, what, parse)`` reads the whole file and hands its bytes to
``parse``; ``read_text`` hands it the text. Whatever goes wrong comes back as
one ``FileError`` (or the subclass the caller names) whose message starts with
the path and says, in a line, what is wrong with it: missing, a folder,
unreadable, empty, not text, or not what it should be (truncated, corrupt or
foreign, as ``parse`` finds it). ``parse`` raises its own ``CoplayError`` for
contents it can name the problem with; the errors listed in ``corrupt`` are
turned into "<path>: <problem> (<first line of the error>)".

The detail passed on from a parser is one line, and never advice to weaken a
safety setting (torch's "re-run with weights_only=False", "allowlist this
global"): a file that holds code or objects is refused, not negotiated with.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO, TypeVar

from coplay.core.errors import CoplayError, FileError

T = TypeVar("T")

# Words that mark a parser's message as advice to load the file less safely.
_UNSAFE_ADVICE = re.compile(r"weights_only|safe_globals|allowlist|trust the source|arbitrary code", re.IGNORECASE)
_LONGEST_DETAIL = 200


def error_detail(error: BaseException) -> str:
    """One safe line about ``error``: the first sentence of its message (torch's unpickler: of its reason).

    Empty when that sentence is advice to weaken a safety setting.
    """
    text = str(error)
    _, marker, reason = text.partition("WeightsUnpickler error:")  # torch gives its reason after its advice
    line = next((part.strip() for part in (reason if marker else text).splitlines() if part.strip()), "")
    line = re.split(r"(?<=[.!?])\s+(?=[A-Z(`])", line)[0]  # the sentences after the first are advice
    if _UNSAFE_ADVICE.search(line):
        return ""
    if not line:
        return "it ends early" if isinstance(error, EOFError) else type(error).__name__
    return line if len(line) <= _LONGEST_DETAIL else line[: _LONGEST_DETAIL - 3] + "..."


def read_file(
    path: str | Path,
    what: str,
    parse: Callable[[bytes], T],
    *,
    corrupt: tuple[type[BaseException], ...] = (),
    problem: str | None = None,
    error: type[CoplayError] = FileError,
) -> T:
    """``parse(the file's bytes)``; ``error`` naming the path and the problem if the file cannot be used.

    ``what`` names the file for the messages ("proxy file", "study config");
    ``problem`` is what an error in ``corrupt`` means (default: "not a readable
    <what> (truncated or corrupt?)").
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise error(f"{path}: no such {what}") from None
    except IsADirectoryError:
        raise error(f"{path}: a folder, not a {what}") from None
    except NotADirectoryError:
        raise error(f"{path}: no such {what} ({path.parent} is a file, not a folder)") from None
    except PermissionError:
        raise error(f"{path}: cannot be read (permission denied)") from None
    except OSError as failure:
        raise error(f"{path}: cannot be read ({failure.strerror or error_detail(failure)})") from None
    if not data:
        raise error(f"{path}: empty, not a {what}")
    try:
        return parse(data)
    except CoplayError:
        raise
    except corrupt as failure:
        detail = error_detail(failure)
        said = problem or f"not a readable {what} (truncated or corrupt?)"
        raise error(f"{path}: {said}" + (f" ({detail})" if detail else "")) from None


def read_text(
    path: str | Path,
    what: str,
    parse: Callable[[str], T],
    *,
    corrupt: tuple[type[BaseException], ...] = (),
    problem: str | None = None,
    error: type[CoplayError] = FileError,
) -> T:
    """``read_file`` for a text file (UTF-8): ``parse`` gets the text; a binary file is refused as not text."""
    path = Path(path)

    def decoded(data: bytes) -> T:
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as failure:
            raise error(f"{path}: not a text file (byte {failure.start} is not UTF-8), so not a {what}") from None
        if "\x00" in text:
            raise error(f"{path}: not a text file (it holds NUL bytes), so not a {what}")
        return parse(text)

    return read_file(path, what, decoded, corrupt=corrupt, problem=problem, error=error)


def write_atomic(
    path: str | Path, data: bytes | memoryview | str | Callable[[BinaryIO], object], *, durable: bool = False
) -> Path:
    """Write ``data`` to ``path`` so that readers see all of it or none: to ``path.tmp``, then renamed over it.

    ``data`` is bytes, text (written as UTF-8), or a function that writes the file into the open binary file it is
    given (``torch.save``'s form: nothing is held twice in memory). With ``durable`` the file and then its folder are
    fsync'd, so the rename itself survives a power cut. Returns ``path``.
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    if callable(data):
        with open(tmp, "wb") as file:
            data(file)
            file.flush()
            if durable:
                os.fsync(file.fileno())
    else:
        view = memoryview(data.encode() if isinstance(data, str) else data)
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            while view:  # os.write may write less than asked
                view = view[os.write(fd, view) :]
            if durable:
                os.fsync(fd)
        finally:
            os.close(fd)
    os.replace(tmp, path)
    if durable:
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    return path
