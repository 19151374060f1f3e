"""The paper's analysis: the test-drive grid and agent correlations, cross-play (with the paper's
own-agent-first-and-last order), learning curves over participants, the score-against-correlation
relation, the HTML report, and the whole study in simulation (``coplay study``).

- ``testdrive``: the grid of states (``GRID``, ``grid_states``), an agent's actions on it (``drive``) and the
  correlations between agents (``correlation_matrix``, ``cell_correlation``); ``testdrive_output``:
  ``run_testdrive`` and its tables and figures;
- ``crossplay``: the schedule of a participant's blocks (``schedule``) and playing it (``crossplay.crossplay``);
  ``crossplay_output``: ``run_crossplay`` and its tables and figures;
- ``curves``: the co-learning curve (``history_of``, ``colearning_curve``), the relation of score to
  correlation (``relation``, ``fit``), the agent against the expert's (``agent_vs_expert``), and their plots;
- ``report``: ``build_report``, the HTML page over a folder of results;
- ``study_config`` and ``study``: a study as data (``load_study_config``, ``StudyConfig``) and ``run_study``.

Each name is imported from its module on first use: ``import coplay.analysis`` loads neither pandas nor
matplotlib nor torch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from coplay.core.lazy import lazy_exports

if TYPE_CHECKING:
    from coplay.analysis.crossplay import schedule
    from coplay.analysis.crossplay_output import run_crossplay, write_crossplay
    from coplay.analysis.curves import (
        agent_vs_expert,
        colearning_curve,
        fit,
        history_of,
        plot_agent_vs_expert,
        plot_colearning_curve,
        plot_relation,
        relation,
    )
    from coplay.analysis.report import build_report
    from coplay.analysis.study import run_study
    from coplay.analysis.study_config import StudyConfig, StudyConfigError, load_study_config, parse_study_config
    from coplay.analysis.testdrive import GRID, GRID_SIZE, cell_correlation, correlation_matrix, drive, grid_states
    from coplay.analysis.testdrive_output import run_testdrive, write_testdrive

# Which module holds each public name (``crossplay`` is left out: it names the module too).
_MODULES = {
    "crossplay": ("schedule",),
    "crossplay_output": ("run_crossplay", "write_crossplay"),
    "curves": (
        "agent_vs_expert",
        "colearning_curve",
        "fit",
        "history_of",
        "plot_agent_vs_expert",
        "plot_colearning_curve",
        "plot_relation",
        "relation",
    ),
    "report": ("build_report",),
    "study": ("run_study",),
    "study_config": ("StudyConfig", "StudyConfigError", "load_study_config", "parse_study_config"),
    "testdrive": ("GRID", "GRID_SIZE", "cell_correlation", "correlation_matrix", "drive", "grid_states"),
    "testdrive_output": ("run_testdrive", "write_testdrive"),
}

__all__ = [
    "GRID",
    "GRID_SIZE",
    "StudyConfig",
    "StudyConfigError",
    "agent_vs_expert",
    "build_report",
    "cell_correlation",
    "colearning_curve",
    "correlation_matrix",
    "drive",
    "fit",
    "grid_states",
    "history_of",
    "load_study_config",
    "parse_study_config",
    "plot_agent_vs_expert",
    "plot_colearning_curve",
    "plot_relation",
    "relation",
    "run_crossplay",
    "run_study",
    "run_testdrive",
    "schedule",
    "write_crossplay",
    "write_testdrive",
]


__getattr__, __dir__ = lazy_exports(__name__, _MODULES)
