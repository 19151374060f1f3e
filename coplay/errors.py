"""CoplayError: the base of every error coplay raises on purpose, so a command can tell them from bugs.

Each subclass also derives from the builtin error it always was (``ValueError``
for a bad file or setting, ``RuntimeError`` for a stopped robot), so code that
caught those keeps working. The CLI catches ``CoplayError`` and nothing wider:
anything else is a bug and keeps its traceback.
"""

from __future__ import annotations


class CoplayError(Exception):
    """An error coplay raised on purpose; its message names what was wrong."""


class ConfigError(CoplayError, ValueError):
    """A setting, argument or configuration value that cannot be used."""
