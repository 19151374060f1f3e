"""The lab application: ``coplay lab run``, a live session on the real tray (``session``: ``SessionConfig``,
``LabSession``). The drivers it runs are ``coplay.hardware``'s.

Each name is imported from its module on first use: ``import coplay.lab`` loads neither torch nor a driver.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from coplay.core.lazy import lazy_exports

if TYPE_CHECKING:
    from coplay.lab.session import LabSession, SessionConfig, SessionConfigError

_MODULES = {"session": ("LabSession", "SessionConfig", "SessionConfigError")}

__all__ = ["LabSession", "SessionConfig", "SessionConfigError"]

__getattr__, __dir__ = lazy_exports(__name__, _MODULES)
