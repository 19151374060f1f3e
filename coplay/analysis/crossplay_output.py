"""`coplay crossplay` as a function, and what it writes: every trial, the summary tables, a heat map, box plots."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from coplay.analysis.crossplay import Block, check_trials, crossplay_vector, schedule
from coplay.core.plotting import pyplot, save
from coplay.play import Summary

ROLE_LABELS = {"own-first": "own, first", "own-last": "own, last"}


def _labelled(rows: pd.DataFrame) -> pd.DataFrame:
    """Rows with a ``column`` to draw them under: the agent, or "own, first" / "own, last" for a partner's own."""
    role = rows["role"] if "role" in rows else pd.Series("other", index=rows.index)
    return rows.assign(role=role, column=[ROLE_LABELS.get(r, a) for r, a in zip(role, rows["agent"], strict=True)])


def run_crossplay(
    agents: Mapping[str, str],
    partners: Mapping[str, str],
    out: str | Path,
    *,
    trials: int,
    seat: str = "tilt_x",
    seed: int = 0,
    order: str = "random",
    swap: bool = False,
    own: Mapping[str, str] | None = None,
    preset: str = "paper",
    progress: bool = True,
    population: bool = True,
) -> dict[str, Path]:
    """``coplay crossplay``: ``agents`` and ``partners`` are {name: partner spec}; play them all and write the results.

    Every spec is built in every seat it will take before any trial is played, so a typo fails at once. The
    blocks play at once, as the worlds of one vector env (``crossplay_vector``), trial for trial the sequential
    ``crossplay``, to the bit. ``population`` (on by default): the learned agents act in one batched forward
    per frame; off, each acts alone. Either way the rows are the same (the agents play in float64, where the
    batch's rounding does not reach their float32 actions); on is faster.
    """
    from tqdm import tqdm

    from coplay.env import MazeEnv, other_seat
    from partners import make_partner

    check_trials(trials)
    env = MazeEnv(preset=preset)
    other = other_seat(seat)
    for specs, own_seat in ((agents, seat), (partners, other)):
        for spec in specs.values():
            for where in (own_seat, seat if own_seat == other else other) if swap else (own_seat,):
                make_partner(spec, env.config, seat=where)

    def factory(spec: str) -> Any:
        return lambda where: make_partner(spec, env.config, seat=where)

    play: dict[str, Any] = {"seat": seat, "seed": seed, "order": order, "swap": swap, "own": dict(own or {})}
    blocks = schedule(list(agents), list(partners), **play)
    bar = tqdm(total=len(blocks), desc="cross-play", unit="block", disable=not progress)

    def on_block(block: Block, summary: Summary) -> None:
        bar.set_postfix_str(f"{block.partner} with {block.agent}: score {summary.mean_score:.0f}")
        bar.update(1)

    rows = crossplay_vector(
        {n: factory(s) for n, s in agents.items()}, {n: factory(s) for n, s in partners.items()},
        trials=trials, config=env.config, on_block=on_block, population=population, **play,
    )  # fmt: skip
    bar.close()
    settings = {
        **play, "trials": trials, "preset": preset, "agents": dict(agents), "partners": dict(partners),
        "orders": {p: [b.agent for b in blocks if b.partner == p and b.seat == seat] for p in partners},
    }  # fmt: skip
    return write_crossplay(rows, out, settings)


def summary_table(rows: pd.DataFrame) -> pd.DataFrame:
    """Success rate, mean score, its standard error and n per (partner, agent, agent seat, role)."""
    grouped = _labelled(rows).groupby(["partner", "agent", "agent_seat", "role"], sort=False)
    table = grouped.agg(
        success_rate=("success", "mean"), mean_score=("score", "mean"), score_sem=("score", "sem"), n=("score", "size")
    )
    return table.reset_index()


def agent_table(rows: pd.DataFrame) -> pd.DataFrame:
    """Per agent (a partner's own agent as "own, first" and "own, last"): each partner's mean score, then the
    mean and SEM of those over partners: the paper's comparison of agents over participants."""
    per_partner = _labelled(rows).groupby(["column", "partner"], sort=False)["score"].mean().reset_index()
    table = per_partner.groupby("column", sort=False)["score"].agg(["mean", "sem", "size"]).reset_index()
    return table.rename(columns={"column": "agent", "mean": "mean_score", "sem": "sem_over_partners",
                                 "size": "partners"})  # fmt: skip


def write_crossplay(rows: list[dict[str, Any]], out: str | Path, settings: dict[str, Any]) -> dict[str, Path]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    frame = pd.DataFrame(rows)
    table = summary_table(frame)
    written = {"trials": out / "trials.csv", "summary": out / "summary.csv", "settings": out / "settings.json"}
    frame.to_csv(written["trials"], index=False)
    table.to_csv(written["summary"], index=False)
    if (frame["role"] != "other").any():
        written["agents"] = out / "agents.csv"
        agent_table(frame).to_csv(written["agents"], index=False)
    written["settings"].write_text(json.dumps(settings, indent=1))
    written["heatmap"] = _heatmap(table, out / "heatmap.png")
    written["boxplot"] = _boxplot(frame, out / "boxplot.png")
    return written


def _heatmap(table: pd.DataFrame, path: Path) -> Path:
    plt = pyplot()
    grid = _labelled(table).pivot_table(index="partner", columns="column", values="mean_score", sort=False)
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


PANELS_PER_ROW = 4


def _boxplot(frame: pd.DataFrame, path: Path) -> Path:
    plt = pyplot()
    frame = _labelled(frame)
    partners = list(dict.fromkeys(frame["partner"]))
    agents = list(dict.fromkeys(frame["column"]))
    rows, columns = -(-len(partners) // PANELS_PER_ROW), min(len(partners), PANELS_PER_ROW)
    size = (1.2 + 0.7 * len(agents) * columns, 0.6 + 3.4 * rows)
    fig, axes = plt.subplots(rows, columns, figsize=size, dpi=110, squeeze=False, sharey=True)
    for axis, partner in zip(axes.flat, partners, strict=False):
        mine = frame[frame["partner"] == partner]
        played = [a for a in agents if (mine["column"] == a).any()]
        axis.boxplot([mine[mine["column"] == a]["score"].to_numpy() for a in played], tick_labels=played)
        axis.set_title(f"partner {partner}", fontsize=8)
        axis.tick_params(axis="x", rotation=60, labelsize=7)
    for axis in axes.flat[len(partners) :]:
        axis.set_visible(False)
    for row in axes:
        row[0].set_ylabel("score")
    axes[0][0].set_ylim(-5, 205)
    return save(fig, path)
