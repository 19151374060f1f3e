"""uvicorn's server, told first when it is asked to stop (in a module of its own: importing uvicorn is not cheap,
and ``coplay.web.server`` loads it only when it serves)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import uvicorn


class StoppingServer(uvicorn.Server):
    """uvicorn's server, calling ``on_exit()`` as soon as Ctrl-C or SIGTERM arrives, before uvicorn closes any
    connection: the sessions must know they are stopping before their pages seem to go away, or a trial cut short
    would pass for a ``disconnected`` one that ended."""

    def __init__(self, config: uvicorn.Config, *, on_exit: Callable[[], None] | None = None) -> None:
        super().__init__(config)
        self.on_exit = on_exit

    def handle_exit(self, sig: int, frame: Any) -> None:
        if self.on_exit is not None:
            self.on_exit()
        super().handle_exit(sig, frame)
