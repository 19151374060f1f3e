"""CoplayError: the base of every error coplay raises on purpose, so a command can tell them from bugs.

Each subclass also derives from the builtin error it always was (``ValueError``
for a bad file or setting, ``FileExistsError`` for an output folder in use,
``RuntimeError`` for a stopped robot), so code that caught those keeps working.
The CLI catches ``CoplayError`` and nothing wider: anything else is a bug and
keeps its traceback. A message names what was wrong (the argument, the file)
and says it in a line or two.
"""

from __future__ import annotations


class CoplayError(Exception):
    """An error coplay raised on purpose; its message names what was wrong."""


class ConfigError(CoplayError, ValueError):
    """A setting, argument or configuration value that cannot be used."""


class FileError(CoplayError, ValueError):
    """A file that cannot be used: missing, a folder, unreadable, empty, truncated, corrupt or foreign.

    ``coplay.core.files.read_file`` raises it (or the subclass its caller names).
    """


class OutputExistsError(CoplayError, FileExistsError):
    """An output folder that already holds something coplay will not overwrite (resume it, or choose another)."""
