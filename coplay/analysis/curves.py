"""Figures over participants: the co-learning curve, and cross-play score against agent correlation.

- ``colearning_curve``: success per 10-trial block of training, mean and SEM
  over participants (SPEC item 7), from each participant's trial history
  (a training run's ``trials.csv``).
- ``history_of``: a trial history from a training run's folder or from a
  recorded session (every complete recorded trial counts as training play).
- ``relation``: per participant and test agent, the participant's cross-play
  score with that agent against the test-drive correlation of that agent
  with the participant's own agent; with the fitted line and Pearson's r.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from coplay.core.errors import ConfigError, FileError
from coplay.core.files import read_file
from coplay.core.plotting import pyplot, save
from trainers.curves import block_success

# The columns of a training run's trials.csv that the curves read (test rows: also TEST_COLUMNS).
TRIAL_COLUMNS = ("kind", "score", "success")
TEST_COLUMNS = ("step", "agent", "agent_frames")


def history_of(folder: str | Path) -> list[dict[str, Any]]:
    """The trial history in ``folder``: a training run's ``trials.csv``, or a recording's complete trials."""
    from coplay.play import recording

    folder = Path(folder)
    if not folder.exists():
        raise FileError(f"{folder}: no such folder (a training run's or a recording's)")
    if not folder.is_dir():
        raise FileError(f"{folder}: a file, not a training run's or a recording's folder")
    if (folder / "trials.csv").exists():
        return read_trials(folder / "trials.csv")
    if (folder / recording.MANIFEST).exists():
        trials = [t for t in recording.load(folder).trials if t.complete]
        return [{"kind": "train", "trial": t.index, "score": t.entry["score"], "success": bool(t.entry["success"])}
                for t in trials]  # fmt: skip
    raise FileError(f"{folder}: neither a training run (trials.csv) nor a recording ({recording.MANIFEST})")


def read_trials(path: str | Path) -> list[dict[str, Any]]:
    """A training run's trial table (``trials.csv``), checked for the columns the curves read."""

    def parse(data: bytes) -> list[dict[str, Any]]:
        rows = pd.read_csv(io.BytesIO(data))
        kinds = set(rows["kind"]) if "kind" in rows else set()
        needed = TRIAL_COLUMNS + (TEST_COLUMNS if "test" in kinds else ())
        missing = [c for c in needed if c not in rows]
        if missing:
            raise FileError(f"{path}: not a training run's trial table (no column(s) {missing})")
        return rows.to_dict("records")

    return read_file(path, "trial table", parse, corrupt=(ValueError, pd.errors.ParserError),
                     problem="not a readable CSV table")  # fmt: skip


def colearning_curve(histories: Mapping[str, Sequence[dict[str, Any]]], block: int = 10) -> pd.DataFrame:
    """One row per block: mean success over participants, its SEM, and n participants with that block."""
    per_participant = {name: block_success(history, block) for name, history in histories.items()}
    blocks = max((len(b) for b in per_participant.values()), default=0)
    rows = []
    for k in range(blocks):
        values = np.array([b[k] for b in per_participant.values() if len(b) > k])
        sem = values.std(ddof=1) / np.sqrt(len(values)) if len(values) > 1 else float("nan")
        rows.append({"block": k + 1, "mean_success": float(values.mean()), "sem": float(sem), "n": len(values)})
    return pd.DataFrame(rows)


def relation(crossplay: pd.DataFrame, correlations: pd.DataFrame, own: Mapping[str, str]) -> pd.DataFrame:
    """Points (participant, agent, correlation with own agent, mean score) for every agent but the own one.

    ``crossplay`` holds cross-play trials (partner, agent, score), ``correlations``
    the test-drive matrix (agents x agents), ``own`` each participant's (partner
    name's) own agent.
    """
    missing = sorted({a for a in own.values() if a not in correlations.index})
    if missing:
        raise ConfigError(f"own agents {missing} are not in the test-drive's correlation matrix")
    scores = crossplay.groupby(["partner", "agent"], sort=False)["score"].mean()
    points = []
    for participant, own_agent in own.items():
        for (partner, agent), score in scores.items():
            if partner == participant and agent != own_agent and agent in correlations.columns:
                r = float(correlations.loc[own_agent, agent])
                points.append({"participant": participant, "agent": agent, "correlation": r, "mean_score": score})
    return pd.DataFrame(points)


def fit(points: pd.DataFrame) -> tuple[float, float, float]:
    """Slope, intercept and Pearson r of mean score against correlation."""
    x, y = points["correlation"].to_numpy(), points["mean_score"].to_numpy()
    if len(points) < 2 or np.ptp(x) == 0:
        raise ConfigError("a trend needs at least two points with different correlations")
    slope, intercept = np.polyfit(x, y, 1)
    r = float(np.corrcoef(x, y)[0, 1]) if np.ptp(y) > 0 else float("nan")  # all scores equal: r is undefined
    return float(slope), float(intercept), r


def plot_colearning_curve(curve: pd.DataFrame, path: str | Path) -> Path:
    plt = pyplot()
    fig, axis = plt.subplots(figsize=(6, 3.6), dpi=110)
    axis.errorbar(curve["block"], curve["mean_success"], yerr=curve["sem"].fillna(0), marker="o", capsize=3)
    axis.set_xlabel("block of 10 co-learning trials")
    axis.set_ylabel("success rate (mean ± SEM)")
    axis.set_ylim(0, 1.05)
    axis.set_title(f"co-learning, {int(curve['n'].max())} participants", fontsize=9)
    axis.grid(alpha=0.3)
    return save(fig, path)


def plot_relation(points: pd.DataFrame, path: str | Path) -> Path:
    plt = pyplot()
    slope, intercept, r = fit(points)
    fig, axis = plt.subplots(figsize=(6, 4), dpi=110)
    for participant, mine in points.groupby("participant", sort=False):
        axis.scatter(mine["correlation"], mine["mean_score"], label=participant, s=18)
    xs = np.linspace(points["correlation"].min(), points["correlation"].max(), 2)
    axis.plot(xs, slope * xs + intercept, "k--", label=f"fit: r = {r:.2f}")
    axis.set_xlabel("test-drive correlation of the test agent with the participant's own agent")
    axis.set_ylabel("cross-play mean score")
    axis.legend(fontsize=7)
    axis.grid(alpha=0.3)
    return save(fig, path)


def agent_vs_expert(histories: Mapping[str, Sequence[dict[str, Any]]]) -> pd.DataFrame:
    """Per participant (a pilot-group run): test score with their agent and with another player in its seat.

    Rows: participant, with (``learner`` or the other player's spec), mean_score, sem, n; from the
    last test step of each kind in the run.
    """
    rows = []
    for participant, history in histories.items():
        tests = pd.DataFrame([r for r in history if r["kind"] == "test"])
        if tests.empty:
            continue
        for who, mine in tests.groupby("agent", sort=False):
            last = mine[mine["step"] == mine["step"].max()]["score"]
            sem = float(last.std(ddof=1) / np.sqrt(len(last))) if len(last) > 1 else float("nan")
            rows.append({"participant": participant, "with": who, "mean_score": float(last.mean()), "sem": sem,
                         "n": len(last)})  # fmt: skip
    return pd.DataFrame(rows)


def plot_agent_vs_expert(table: pd.DataFrame, path: str | Path) -> Path:
    plt = pyplot()
    participants = list(dict.fromkeys(table["participant"]))
    kinds = list(dict.fromkeys(table["with"]))
    fig, axis = plt.subplots(figsize=(max(5.0, 1.5 + 0.9 * len(participants)), 3.8), dpi=110)
    width = 0.8 / len(kinds)
    for k, who in enumerate(kinds):
        mine = table[table["with"] == who].set_index("participant").reindex(participants)
        xs = np.arange(len(participants)) + (k - (len(kinds) - 1) / 2) * width
        label = "with their agent" if who == "learner" else f"with {who} in the agent's seat"
        axis.bar(xs, mine["mean_score"], width, yerr=mine["sem"].fillna(0), capsize=3, label=label)
    axis.set_xticks(range(len(participants)), participants, rotation=30, ha="right", fontsize=8)
    axis.set_ylabel("test score (mean ± SEM)")
    axis.set_ylim(0, 200)
    axis.legend(fontsize=7, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=len(kinds), frameon=False)
    return save(fig, path)
