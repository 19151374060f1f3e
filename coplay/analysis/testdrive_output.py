"""What ``coplay testdrive`` writes: the actions with the grid's definition, the correlation table and figures."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from coplay.analysis.testdrive import GRID, GRID_SIZE, cell_correlation, correlation_matrix, grid_definition
from coplay.core.config import MazeConfig
from coplay.core.errors import ConfigError
from coplay.core.plotting import pyplot, save


def run_testdrive(
    sources: Mapping[str, str | Path], out: str | Path, *, reference: str | None = None, progress: bool = True
) -> dict[str, Path]:
    """``coplay testdrive``: drive every agent ({name: checkpoint}) over the grid and write the results.

    The agents of one seat and network shape are driven in one batched pass (``drive_all``).
    """
    import time

    from coplay.analysis.testdrive import drive_all, grid_states
    from partners.learned import LearnedPartner

    if reference is not None and reference not in sources:
        raise ConfigError(f"the reference {reference!r} is not among the agents {list(sources)}")
    agents = {name: LearnedPartner(path) for name, path in sources.items()}  # every file checked before the work
    states = grid_states()
    start = time.perf_counter()
    actions = drive_all(agents, states)
    if progress:
        print(f"test-drive: {len(agents)} agents, {GRID_SIZE:,} states in {time.perf_counter() - start:.2f} s")
    return write_testdrive(actions, out, reference=reference, sources={n: str(p) for n, p in sources.items()})


def write_testdrive(
    actions: Mapping[str, np.ndarray],
    out: str | Path,
    *,
    reference: str | None = None,
    sources: Mapping[str, str] | None = None,
    config: MazeConfig | None = None,
) -> dict[str, Path]:
    """Write actions.npz, grid.json, correlation.csv/png and, with a ``reference``, the spatial heat maps."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names, matrix = correlation_matrix(actions)
    written = {"actions": out / "actions.npz", "grid": out / "grid.json", "table": out / "correlation.csv"}
    arrays: dict[str, Any] = {name: np.asarray(actions[name]) for name in names}
    np.savez_compressed(written["actions"], **arrays)
    meta = {"states": len(next(iter(actions.values()))), "axes": grid_definition(), "agents": dict(sources or {})}
    written["grid"].write_text(json.dumps(meta, indent=1))
    pd.DataFrame(matrix, index=names, columns=names).to_csv(written["table"])
    written["matrix"] = plot_matrix(names, matrix, out / "correlation.png")
    if reference is not None:
        if reference not in actions:
            raise ConfigError(f"the reference {reference!r} is not among the agents {names}")
        others = {n: cell_correlation(actions[n], actions[reference]) for n in names if n != reference}
        if others:
            spatial = out / "spatial_correlation.png"
            written["spatial"] = plot_spatial(others, reference, spatial, config or MazeConfig())
    return written


def plot_matrix(names: list[str], matrix: np.ndarray, path: Path) -> Path:
    plt = pyplot()
    size = 2.5 + 0.6 * len(names)
    fig, axis = plt.subplots(figsize=(size + 1.2, size), dpi=110)
    image = axis.imshow(matrix, vmin=-1, vmax=1, cmap="RdBu_r")
    axis.set_xticks(range(len(names)), names, rotation=45, ha="right", fontsize=8)
    axis.set_yticks(range(len(names)), names, fontsize=8)
    for i in range(len(names)):
        for j in range(len(names)):
            shade = "white" if abs(matrix[i, j]) > 0.6 else "black"  # legible on dark cells too
            axis.text(j, i, f"{matrix[i, j]:.2f}", ha="center", va="center", fontsize=7, color=shade)
    fig.colorbar(image, ax=axis, label="Pearson correlation of test-drive actions")
    axis.set_title(f"test-drive: {GRID_SIZE:,} states (9 x 9 tray cells x 5^6)", fontsize=9)
    return save(fig, path)


PANELS_PER_ROW = 5


def plot_spatial(cells: Mapping[str, np.ndarray], reference: str, path: Path, config: MazeConfig) -> Path:
    """Per agent, its correlation with ``reference`` in each tray cell, over the tray with its walls and goal."""
    plt = pyplot()
    from matplotlib.patches import Circle, Rectangle

    xs, ys = GRID[0].values, GRID[1].values
    half_cell = (xs[1] - xs[0]) / 2
    extent = (xs[0] - half_cell, xs[-1] + half_cell, ys[0] - half_cell, ys[-1] + half_cell)
    rows, columns = -(-len(cells) // PANELS_PER_ROW), min(len(cells), PANELS_PER_ROW)
    size = (3.2 * columns + 1.0, 3.2 * rows + 0.2)
    fig, axes = plt.subplots(rows, columns, figsize=size, dpi=110, squeeze=False, layout="constrained")
    image = None
    for axis, (name, grid) in zip(axes.flat, cells.items(), strict=False):
        # grid is [x, y]: imshow wants rows = y, with y up.
        image = axis.imshow(grid.T, origin="lower", extent=extent, vmin=-1, vmax=1, cmap="RdBu_r")
        h = config.half_size
        axis.add_patch(Rectangle((-h, -h), 2 * h, 2 * h, fill=False, lw=1.5, color="k"))
        for x1, y1, x2, y2 in config.walls:
            axis.plot([x1, x2], [y1, y2], color="k", lw=3)
        axis.add_patch(Circle(config.goal_position, config.goal_radius, fill=False, lw=1.5, color="k"))
        axis.set_xlim(-h, h)
        axis.set_ylim(-h, h)
        axis.set_aspect("equal")
        axis.set_title(f"{name} vs {reference}", fontsize=8)
        axis.set_xlabel("x (m)")
    for axis in axes.flat[len(cells) :]:
        axis.set_visible(False)
    for row in axes:
        row[0].set_ylabel("y (m)")
    fig.colorbar(image, ax=axes.ravel().tolist(), label="correlation within the cell")
    return save(fig, path, tight=False)  # constrained layout places the shared colour bar; tight_layout would fight it
