"""matplotlib for files only (every coplay figure is a PNG written headless)."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

# pyplot's figures live in one registry that is not thread-safe: threads that draw (browser sessions that end at
# the same time) take turns under this lock.
FIGURE_LOCK = threading.RLock()


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend: no display needed, imported only when a figure is drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig: Any, path: str | Path, *, tight: bool = True) -> Path:
    """Write ``fig`` to ``path`` and free it."""
    import matplotlib.pyplot as plt

    if tight:
        fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path
