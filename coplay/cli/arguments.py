"""What every subcommand shares: a parser that says its error in one line, and argument types that check values.

An argument type refuses a bad value while the command line is parsed, so a
command prints nothing of its work before it has checked every argument: the
error names the argument (``argument --trials: must be at least 1, got -3``).
The checks that need more than one argument, or a file, are ``check_*`` here,
called by a subcommand's ``run`` before it starts.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

from coplay.core.errors import ConfigError

SEED_LIMIT = 2**32  # seeds are 0 .. 2**32 - 1: numpy, torch and gymnasium all take those


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose error is one line (not the usage, which can take ten), and whose help text
    may be made when it is shown (``describe=``, ``epilog_of=``: a function), so that building the parser
    imports nothing heavy."""

    def __init__(
        self,
        *args: Any,
        describe: Callable[[], str] | None = None,
        epilog_of: Callable[[], str] | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(*args, **kwargs)
        self._describe, self._epilog_of = describe, epilog_of

    def format_help(self) -> str:
        if self._describe is not None:
            self.description, self._describe = self._describe(), None
        if self._epilog_of is not None:
            self.epilog, self._epilog_of = self._epilog_of(), None
        return super().format_help()

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def integer(minimum: int, maximum: int | None = None, *, what: str = "") -> Callable[[str], int]:
    """An argument type: a whole number in [minimum, maximum]."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a whole number{what}, got {text!r}") from None
        if value < minimum or (maximum is not None and value > maximum):
            allowed = f"at least {minimum:,}" if maximum is None else f"from {minimum:,} to {maximum:,}"
            raise argparse.ArgumentTypeError(f"must be {allowed}{what}, got {text}")
        return value

    parse.__name__ = "integer"
    return parse


def number(*, low: float | None = None, high: float | None = None, positive: bool = False) -> Callable[[str], float]:
    """An argument type: a finite number, > 0 with ``positive``, within [low, high] where given."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
        if positive and not value > 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
        if low is not None and value < low:
            raise argparse.ArgumentTypeError(f"must be at least {low:g}, got {text}")
        if high is not None and value > high:
            raise argparse.ArgumentTypeError(f"must be at most {high:g}, got {text}")
        return value

    parse.__name__ = "number"
    return parse


seed = integer(0, SEED_LIMIT - 1)
count = integer(1, 100_000)  # trials, blocks, epochs: a trial file's number has five digits
port = integer(1, 65_535)


def add_seed(parser: argparse.ArgumentParser, *, help: str, default: int | None = 0) -> None:
    tail = " (default %(default)s)" if default is not None else ""
    parser.add_argument("--seed", type=seed, default=default, help=help + tail)


def check_output_folder(path: str | Path, argument: str) -> Path:
    """``path`` if a folder can be made (or used) there; ConfigError naming ``argument`` otherwise."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{argument} {path}: a file, not a folder")
    _check_writable(path, argument)
    return path


def check_output_file(path: str | Path, argument: str) -> Path:
    """``path`` if a file can be written there; ConfigError naming ``argument`` otherwise."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{argument} {path}: a folder, not a file")
    _check_writable(path.parent, argument, path)
    return path


def _check_writable(folder: Path, argument: str, shown: Path | None = None) -> None:
    """The nearest folder that exists at or above ``folder`` must be one, and writable."""
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise ConfigError(f"{argument} {shown or folder}: {existing} is a file, not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ConfigError(f"{argument} {shown or folder}: cannot write in {existing} (permission denied)")


def check_folder(path: str | Path, argument: str, what: str = "folder") -> Path:
    """``path`` if it is an existing folder; ConfigError naming ``argument`` otherwise."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"{argument} {path}: no such {what}")
    if not path.is_dir():
        raise ConfigError(f"{argument} {path}: a file, not a {what}")
    return path


def named_specs(
    specs: Sequence[str], *, kind: str | None = None, what: str = "players", form: str = "NAME=SPEC"
) -> dict[str, str]:
    """``[NAME=]SPEC`` items by name; a learned agent is named after its folder and file by default.

    With ``kind``, a spec without that prefix gets it (``coplay testdrive`` takes bare checkpoint paths).
    """
    named: dict[str, str] = {}
    for item in specs:
        name, sep, spec = item.partition("=") if "=" in item.split(":", 1)[0] else ("", "", item)
        if sep and not name:
            raise ConfigError(f"{item!r}: the name before '=' is empty; give NAME=SPEC or SPEC")
        if not spec:
            raise ConfigError(f"{item!r}: nothing after the name; give {form}")
        if kind is not None and not spec.startswith(f"{kind}:"):
            spec = f"{kind}:{spec}"
        if not sep:
            spec_kind, _, path = spec.partition(":")
            name = f"{Path(path).parent.name}/{Path(path).stem}" if spec_kind == "learned" else spec
        if name in named:
            raise ConfigError(f"two {what} are named {name!r}: name them, as in {form}")
        named[name] = spec
    return named


def partner_help() -> str:
    """The partner specs, as ``partners.registry``'s docstring lists them (imported when help is shown)."""
    from partners import registry

    return (registry.__doc__ or "").split("\n\n", 1)[1]


def add_preset_argument(parser: argparse.ArgumentParser) -> None:
    """``--preset``, the maze: a preset (``latency``) or a task id (``maze-latency-v1``), as ``coplay tasks``
    lists them; one thing (``coplay.core.config.MAZES``)."""
    from coplay.core.config import MAZE_NAMES

    parser.add_argument(
        "--preset", default="paper", choices=MAZE_NAMES, metavar="PRESET",
        help="the maze: a preset (paper, latency, ...) or a task id (maze-latency-v1), as coplay tasks lists them "
        "(default %(default)s)",
    )  # fmt: skip
