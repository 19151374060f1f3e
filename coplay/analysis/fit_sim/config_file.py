"""The fitted config as a file: ``write_config`` writes it as TOML (``config_toml``, ``coplay.core.config``'s
format) headed by the fit's estimates, and ``load_config`` reads it back."""

from __future__ import annotations

import datetime
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING

from coplay.analysis.fit_sim.recordings import FitError
from coplay.core.config import MazeConfig
from coplay.core.config import config_to_toml as config_toml  # fit-sim's output format
from coplay.core.errors import ConfigError
from coplay.core.files import write_atomic

if TYPE_CHECKING:
    from coplay.analysis.fit_sim.report import FitResult


def load_config(path: str | Path) -> MazeConfig:
    """The MazeConfig of a TOML file written by ``write_config`` (or by hand, with any of its fields)."""
    from coplay.core.config import config_from_dict
    from coplay.core.files import read_text

    data = read_text(Path(path), "maze config", tomllib.loads, corrupt=(tomllib.TOMLDecodeError,),
                     problem="not valid TOML", error=FitError)  # fmt: skip
    try:
        return config_from_dict(data, str(path))
    except ConfigError as error:
        raise FitError(str(error)) from None


def write_config(path: str | Path, result: FitResult) -> Path:
    """Write ``result.config`` as TOML, headed by the fit's estimates."""
    stamp = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    header = [f"MazeConfig fitted by coplay fit-sim ({stamp}) from {len(result.trials)} trials of:",
              *(f"  {r}" for r in result.recordings), "Estimates (95% intervals):",
              *(f"  {e.describe()}" for e in result.estimates), *(f"note: {n}" for n in result.notes), ""]  # fmt: skip
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_atomic(path, config_toml(result.config, header))
