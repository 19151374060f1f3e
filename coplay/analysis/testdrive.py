"""The test-drive (SPEC, "The experiments", item 6): every agent's mean action on one fixed grid of states.

The grid crosses x and y every 5.5 cm over [-0.22, 0.22] m (9 values), both
ball velocities every 0.3 m/s over [-0.6, 0.6], both tray angles every
0.05 rad over [-0.1, 0.1] and both angular rates every 0.2 rad/s over
[-0.4, 0.4] (5 values each): 9 x 9 x 5^6 = 1,265,625 states. Agents are
compared by the Pearson correlation of their action vectors, over the whole
grid or within each of the 9 x 9 tray cells.

``drive_all`` drives many agents: the learned ones of one seat and network
shape together, as one ``partners.learned_population.LearnedPopulation`` in one
batched pass over the grid, any others one at a time.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from coplay.core.errors import ConfigError
from coplay.physics.tray import STATE_NAMES


@dataclass(frozen=True)
class Axis:
    name: str
    low: float
    high: float
    step: float

    @property
    def values(self) -> np.ndarray:
        count = round((self.high - self.low) / self.step) + 1
        return np.linspace(self.low, self.high, count)


# In STATE_NAMES order: x, y, x_dot, y_dot, theta, phi, theta_dot, phi_dot.
GRID = (
    Axis("x", -0.22, 0.22, 0.055),
    Axis("y", -0.22, 0.22, 0.055),
    Axis("x_dot", -0.6, 0.6, 0.3),
    Axis("y_dot", -0.6, 0.6, 0.3),
    Axis("theta", -0.1, 0.1, 0.05),
    Axis("phi", -0.1, 0.1, 0.05),
    Axis("theta_dot", -0.4, 0.4, 0.2),
    Axis("phi_dot", -0.4, 0.4, 0.2),
)
assert tuple(a.name for a in GRID) == tuple(STATE_NAMES), "the grid's axes follow the observation's order"
GRID_SIZE = int(np.prod([len(a.values) for a in GRID]))


def grid_definition() -> list[dict[str, Any]]:
    """The grid as data (written beside every test-drive's actions)."""
    return [{"name": a.name, "low": a.low, "high": a.high, "step": a.step, "count": len(a.values)} for a in GRID]


def grid_states() -> np.ndarray:
    """Every grid state, [1,265,625, 8] float32, x varying slowest (C order over GRID)."""
    mesh = np.meshgrid(*(a.values for a in GRID), indexing="ij")
    return np.stack([m.reshape(-1) for m in mesh], axis=1).astype(np.float32)


def drive(agent: Any, states: np.ndarray | None = None, *, batch: int = 1 << 16) -> np.ndarray:
    """``agent``'s mean actions on ``states`` (the grid by default), through its batched ``actions`` method."""
    states = grid_states() if states is None else states
    if not callable(getattr(agent, "actions", None)):
        raise TypeError(f"{type(agent).__name__} cannot be test-driven: it has no batched actions(observations)")
    out = np.empty(len(states), dtype=np.float32)
    for start in range(0, len(states), batch):
        out[start : start + batch] = np.asarray(agent.actions(states[start : start + batch])).reshape(-1)
    return out


def drive_all(agents: Mapping[str, Any], states: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Every agent's mean actions on ``states`` (the grid by default), as ``drive`` gives them one by one.

    Learned agents (``LearnedPartner``) of one seat and network shape are driven together in one batched pass
    (a ``LearnedPopulation``); a group of one, or an agent of any other kind, is driven alone.
    """
    states = grid_states() if states is None else states
    learned_module = sys.modules.get("partners.learned")  # loaded already if any agent is a LearnedPartner
    groups: dict[tuple[Any, ...], list[str]] = {}
    for name, agent in agents.items():
        learned = learned_module is not None and isinstance(agent, learned_module.LearnedPartner)
        groups.setdefault(("learned", agent.seat, agent.shape) if learned else ("alone", name), []).append(name)
    actions: dict[str, np.ndarray] = {}
    for key, names in groups.items():
        if key[0] == "alone" or len(names) == 1:
            actions[names[0]] = drive(agents[names[0]], states)
            continue
        from partners.learned_population import LearnedPopulation

        population = LearnedPopulation([agents[n] for n in names])
        for name, row in zip(names, population.actions(states), strict=True):
            actions[name] = row
    return {name: actions[name] for name in agents}


def correlation_matrix(actions: Mapping[str, np.ndarray]) -> tuple[list[str], np.ndarray]:
    """Names and the Pearson correlation of every pair of agents' action vectors."""
    names = list(actions)
    if len(names) < 1:
        raise ConfigError("no agents to correlate")
    lengths = {len(v) for v in actions.values()}
    if len(lengths) != 1:
        raise ConfigError(f"action vectors differ in length: {lengths}")
    # One agent: corrcoef gives a number, not a 1 x 1 matrix.
    return names, np.atleast_2d(np.corrcoef(np.stack([np.asarray(actions[n], dtype=np.float64) for n in names])))


def cell_correlation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The correlation of two agents within each tray cell: [9, 9], indexed [x, y] (NaN where either is constant)."""
    nx, ny = len(GRID[0].values), len(GRID[1].values)
    a = np.asarray(a, dtype=np.float64).reshape(nx, ny, -1)
    b = np.asarray(b, dtype=np.float64).reshape(nx, ny, -1)
    a, b = a - a.mean(-1, keepdims=True), b - b.mean(-1, keepdims=True)
    denominator = np.sqrt((a * a).sum(-1) * (b * b).sum(-1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(denominator > 0, (a * b).sum(-1) / denominator, np.nan)
