"""The safety events and their log.

Every event (a limit cut, tracking lost, a protective stop, an overrun) is
logged with its wall time and goes into the trial's recording through the
env's ``safety_events`` info.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

log = logging.getLogger("coplay.lab")


def lab_log(path: str | Path) -> logging.Handler:
    """Append the lab's log (``coplay.lab``: safety events, overruns, how a session ended) to ``path``."""
    handler = logging.FileHandler(path)
    handler.setFormatter(logging.Formatter("%(asctime)s %(process)d %(levelname)s %(message)s"))
    logging.getLogger("coplay.lab").addHandler(handler)
    return handler


def safety_event(kind: str, detail: str, **facts: object) -> dict[str, Any]:
    """A safety event as recordings keep it: wall time, monotonic time, kind, detail and any facts."""
    event = {"time": time.time(), "monotonic": time.monotonic(), "kind": kind, "detail": detail, **facts}
    log.warning("%s: %s", kind, detail)
    return event
