"""What ``coplay crossplay`` writes: every trial, the summary table, a heat map and box plots."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from coplay.plotting import pyplot, save


def summary_table(rows: pd.DataFrame) -> pd.DataFrame:
    """Success rate, mean score, its standard error and n per (partner, agent, agent seat)."""
    grouped = rows.groupby(["partner", "agent", "agent_seat"], sort=False)
    table = grouped.agg(
        success_rate=("success", "mean"), mean_score=("score", "mean"), score_sem=("score", "sem"), n=("score", "size")
    )
    return table.reset_index()


def write_crossplay(rows: list[dict[str, Any]], out: str | Path, settings: dict[str, Any]) -> dict[str, Path]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    frame = pd.DataFrame(rows)
    table = summary_table(frame)
    written = {"trials": out / "trials.csv", "summary": out / "summary.csv", "settings": out / "settings.json"}
    frame.to_csv(written["trials"], index=False)
    table.to_csv(written["summary"], index=False)
    written["settings"].write_text(json.dumps(settings, indent=1))
    written["heatmap"] = _heatmap(table, out / "heatmap.png")
    written["boxplot"] = _boxplot(frame, out / "boxplot.png")
    return written


def _heatmap(table: pd.DataFrame, path: Path) -> Path:
    plt = pyplot()
    grid = table.pivot_table(index="partner", columns="agent", values="mean_score", sort=False)
    fig, axis = plt.subplots(figsize=(2.5 + 0.9 * grid.shape[1], 1.8 + 0.5 * grid.shape[0]), dpi=110)
    image = axis.imshow(grid.to_numpy(), vmin=0, vmax=200, cmap="viridis", aspect="auto")
    axis.set_xticks(range(grid.shape[1]), grid.columns, rotation=45, ha="right", fontsize=8)
    axis.set_yticks(range(grid.shape[0]), grid.index, fontsize=8)
    for i in range(grid.shape[0]):
        for j in range(grid.shape[1]):
            value = grid.iat[i, j]
            shade = "black" if value > 120 else "white"  # legible on viridis' light and dark ends
            text = "" if np.isnan(value) else f"{value:.0f}"
            axis.text(j, i, text, ha="center", va="center", fontsize=7, color=shade)
    fig.colorbar(image, ax=axis, label="mean score")
    axis.set_xlabel("agent")
    axis.set_ylabel("partner")
    return save(fig, path)


def _boxplot(frame: pd.DataFrame, path: Path) -> Path:
    plt = pyplot()
    partners = list(dict.fromkeys(frame["partner"]))
    agents = list(dict.fromkeys(frame["agent"]))
    fig, axes = plt.subplots(1, len(partners), figsize=(1.2 + 0.7 * len(agents) * len(partners), 3.6), dpi=110,
                             squeeze=False, sharey=True)  # fmt: skip
    for axis, partner in zip(axes[0], partners, strict=True):
        mine = frame[frame["partner"] == partner]
        axis.boxplot([mine[mine["agent"] == a]["score"].to_numpy() for a in agents], tick_labels=agents)
        axis.set_title(f"partner {partner}", fontsize=8)
        axis.tick_params(axis="x", rotation=60, labelsize=7)
    axes[0][0].set_ylabel("score")
    axes[0][0].set_ylim(-5, 205)
    return save(fig, path)
