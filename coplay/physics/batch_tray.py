"""BatchTray: N simulated trays of one maze, stepped together on ``mujoco.batch``.

``mujoco.batch.Batch`` steps N simulations of one model on its own thread pool with the GIL released, and keeps
each simulation's whole integration state (the solver's warm start included) as a row of its own, so a world
stepped here follows the same physics, bit for bit, as one ``MujocoTray``. The frame's rules are the ones
``MujocoTray`` runs, taken from the same functions with ``numbers=ARRAYS`` (``coplay.physics.numbers``): the
governor (``safe_rate``), the delayed commands, the tray-frame state (``tray_frame``) and the conservative goal
watch (``steps_clear_of_goal``, ``captured``).

The goal watch is why a segment (of held commands) can take two calls. The worlds whose ball cannot reach the goal
within it take the segment in one ``Batch.step``. Those near the goal take it in one ``Batch.rollout`` that
records their state after every step; each is then checked where ``MujocoTray`` checks it (a step count within
which the ball cannot reach the goal, then the capture rule, and so on), and one caught before the segment's end
is put back in its state at the catch, where ``MujocoTray`` would have stopped.
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import mujoco.batch
import numpy as np

from coplay.core.config import MazeConfig
from coplay.physics.limits import safe_rate
from coplay.physics.mjcf import build_mjcf
from coplay.physics.mujoco_tray import check_start, start_pose, steps_clear_of_goal, tray_frame
from coplay.physics.numbers import ARRAYS
from coplay.physics.tray import PHI, PHI_DOT, THETA, THETA_DOT, X_DOT, Y_DOT, X, Y, captured

# The integration state's fields that mj_step changes, by their bind names and state bits (the rest, the controls
# and applied forces, a step only reads).
_STEPPED = {
    "time": mujoco.mjtState.mjSTATE_TIME,
    "qpos": mujoco.mjtState.mjSTATE_QPOS,
    "qvel": mujoco.mjtState.mjSTATE_QVEL,
    "act": mujoco.mjtState.mjSTATE_ACT,
    "history": mujoco.mjtState.mjSTATE_HISTORY,
    "qacc_warmstart": mujoco.mjtState.mjSTATE_WARMSTART,
    "plastic": mujoco.mjtState.mjSTATE_PLASTIC,
}


def _state_layout(model: mujoco.MjModel) -> dict[str, slice]:
    """Where each field a step changes is in an ``mjSTATE_INTEGRATION`` vector of ``model``, for those it has.

    MuJoCo lays the components out in the order of their bits, each ``mj_stateSize`` long.
    """
    integration = int(mujoco.mjtState.mjSTATE_INTEGRATION)
    bits = [1 << k for k in range(integration.bit_length()) if integration & (1 << k)]
    start = {bit: sum(mujoco.mj_stateSize(model, lower) for lower in bits if lower < bit) for bit in bits}
    layout = {}
    for name, bit in _STEPPED.items():
        size = mujoco.mj_stateSize(model, int(bit))
        if size:
            layout[name] = slice(start[int(bit)], start[int(bit)] + size)
    return layout


_ANGLES, _RATES = [THETA, PHI], [THETA_DOT, PHI_DOT]  # a state's columns, by axis


def _tray_states(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """States in the tray frame, (K, 8), from K rows of the first five qpos and qvel (``tray_frame`` on arrays)."""
    theta, phi, px, py, pz = qpos.T
    wt, wp, vx, vy, vz = qvel.T
    return np.stack(tray_frame(theta, phi, px, py, pz, wt, wp, vx, vy, vz, ARRAYS), axis=1)


class BatchFrame:
    """What ``BatchTray.apply`` did to the worlds it stepped, in their order: arrays of M.

    Attributes:
        in_goal: (M,) bool: the ball met the capture rule during the frame.
        applied: (M, 2) float64: the rates (rad/s) the trays carried out at the frame's end, theta then phi.
        limited: (M, 2) bool: the limits changed the commanded rate.
    """

    __slots__ = ("applied", "in_goal", "limited")

    def __init__(self, in_goal: np.ndarray, applied: np.ndarray, limited: np.ndarray) -> None:
        self.in_goal, self.applied, self.limited = in_goal, applied, limited


class BatchTray:
    """N trays of one ``MazeConfig`` on a ``mujoco.batch.Batch``; ``state`` holds each world's 8 numbers.

    Args:
        config: the maze every world plays.
        n: how many worlds.
        threads: the batch's threads (MuJoCo's own pool; at least 1).
        model: an ``MjModel`` built from ``config`` to share (MuJoCo only reads it); None builds one.

    Raises:
        ValueError: ``n`` or ``threads`` not a positive int.
    """

    def __init__(self, config: MazeConfig, n: int, *, threads: int = 1, model: mujoco.MjModel | None = None) -> None:
        for name, value in (("n", n), ("threads", threads)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"BatchTray {name} must be a positive int, got {value!r}")
        self.config = config
        self.model = model if model is not None else mujoco.MjModel.from_xml_string(build_mjcf(config))
        self.n = n
        self.batch = mujoco.batch.Batch(self.model, n, nthread=threads)
        # Live views of the rows: writing them writes the simulations' state.
        self._qpos, self._qvel, self._ctrl = (self.batch.bind(name) for name in ("qpos", "qvel", "ctrl"))
        self._fields = _state_layout(self.model)
        self._steps = config.steps_per_frame
        self._late, self._early_steps = divmod(config.delay_steps, self._steps)
        # Each world's commands of the last frames, oldest first, so a delay can reach back (MujocoTray's deque).
        self._commands = np.zeros((n, self._late + 2, 2))
        self.state = np.zeros((n, 8))  # each world's state in the tray frame (STATE_NAMES), at its frame's end
        start = np.array([*config.starts[0], 0, 0, 0, 0, 0, 0], dtype=np.float64)
        self.reset(np.arange(n), [start] * n)

    def check_state(self, state: np.ndarray) -> None:
        """Raise ValueError unless a world can start from ``state`` (as ``MujocoTray.check_state``)."""
        check_start(self.config, state)

    def reset(self, worlds: np.ndarray, states: Sequence[np.ndarray]) -> None:
        """Put the given worlds in their states (checked by the caller), as ``MujocoTray.reset`` does one."""
        worlds = np.asarray(worlds, dtype=np.int64)
        if not worlds.size:
            return
        self.batch.reset(worlds, stage=mujoco.mjtStage.mjSTAGE_NONE)
        for i, state in zip(worlds.tolist(), states, strict=True):
            self._qpos[i], self._qvel[i], self._ctrl[i] = start_pose(self.config, state)
            self._commands[i] = (float(state[THETA_DOT]), float(state[PHI_DOT]))
        self.batch.forward(worlds)
        self.state[worlds] = self._read(worlds)

    def apply(self, worlds: np.ndarray, theta_rates: np.ndarray, phi_rates: np.ndarray) -> BatchFrame:
        """One control frame of rate commands (rad/s) in the given worlds; ``state`` follows.

        Args:
            worlds: (M,) indices of the worlds to step, each once.
            theta_rates: (M,) theta's commanded rates (rad/s), finite.
            phi_rates: (M,) phi's.

        Returns:
            The frame's ``BatchFrame``, in the order of ``worlds``.
        """
        commands = self._commands
        commands[worlds] = np.concatenate((commands[worlds, 1:], np.stack((theta_rates, phi_rates), 1)[:, None]), 1)
        late = self._late
        if not self._early_steps:
            return self._segment(worlds, commands[worlds, -1 - late], self._steps)
        # With a delay of q frames and e steps, the first e steps still carry the command of frame k-q-1 and the
        # rest that of frame k-q; a world whose ball is caught in the first part ends its frame there.
        frame = self._segment(worlds, commands[worlds, -2 - late], self._early_steps)
        going = ~frame.in_goal
        if going.any():
            rest = self._segment(worlds[going], commands[worlds[going], -1 - late], self._steps - self._early_steps)
            frame.in_goal[going], frame.applied[going], frame.limited[going] = rest.in_goal, rest.applied, rest.limited
        return frame

    def _segment(self, worlds: np.ndarray, command: np.ndarray, steps: int) -> BatchFrame:
        """Hold ``command`` (M, 2) (after the limits) for ``steps`` physics steps in ``worlds``, watching the goal.

        The worlds whose ball cannot reach the goal within the segment take it in one step call; those near it are
        ``_watched``.
        """
        cfg, s = self.config, self.state[worlds]
        duration = steps * cfg.timestep
        # Both axes at once, (M, 2): theta then phi, as the actuators are.
        applied = safe_rate(s[:, _ANGLES], s[:, _RATES], command, duration, cfg.limits, numbers=ARRAYS)
        self._ctrl[worlds] = applied
        # MujocoTray's schedule: from the segment's start, a step count within which the goal cannot be met, then
        # the capture rule, and so on, until the segment's end or the catch.
        first = np.minimum(steps, np.maximum(1, steps_clear_of_goal(cfg, s[:, X], s[:, Y], s[:, X_DOT], s[:, Y_DOT],
                                                                    ARRAYS)))  # fmt: skip
        far = np.flatnonzero(first == steps)  # checked once, at the segment's end
        near = np.flatnonzero(first < steps)
        here, in_goal = np.empty((len(worlds), 8)), np.zeros(len(worlds), dtype=bool)
        if far.size:
            self.batch.step(worlds[far], nstep=steps)
            here[far] = now = self._read(worlds[far])
            in_goal[far] = captured(cfg, now[:, X], now[:, Y], now[:, X_DOT], now[:, Y_DOT])
        if near.size:
            in_goal[near], here[near] = self._watched(worlds[near], first[near], steps)
        self.state[worlds] = here
        return BatchFrame(in_goal, applied, applied != command)

    def _watched(self, worlds: np.ndarray, first: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray]:
        """Step worlds near the goal through the segment, checked where ``MujocoTray`` checks them (the first
        time after ``first`` steps); whether each was caught, and its state (K, 8) at its last check.

        One rollout records every step's state; the checks then run over the record, and a world caught before
        the segment's end is put back in its state at the catch.
        """
        cfg, spec = self.config, mujoco.mjtState.mjSTATE_INTEGRATION
        record = self.batch.rollout(steps, record=(spec,), ids=worlds)[spec]  # (K, steps, nstate)
        states = self._tray_states(record.reshape(-1, record.shape[2])).reshape(len(worlds), steps, 8)
        x, y, x_dot, y_dot = states[..., X], states[..., Y], states[..., X_DOT], states[..., Y_DOT]
        caught = captured(cfg, x, y, x_dot, y_dot)
        ahead = np.maximum(1, steps_clear_of_goal(cfg, x, y, x_dot, y_dot, ARRAYS))  # to the next check, from each
        rows, at = np.arange(len(worlds)), first.copy()
        left = rows[~caught[rows, at - 1]]
        while left.size:
            at[left] = reached = np.minimum(steps, at[left] + ahead[left, at[left] - 1])
            left = left[~caught[left, reached - 1] & (reached < steps)]
        cut = np.flatnonzero(at < steps)  # caught before the segment's end: back to the state at the catch
        if cut.size:
            self._restore(worlds[cut], record[cut, at[cut] - 1])
        return caught[rows, at - 1], states[rows, at - 1]

    def _read(self, worlds: np.ndarray) -> np.ndarray:
        """The worlds' states in the tray frame, (M, 8), from their qpos and qvel now."""
        return _tray_states(self._qpos[worlds, :5], self._qvel[worlds, :5])

    def _tray_states(self, vectors: np.ndarray) -> np.ndarray:
        """States in the tray frame, (K, 8), of integration state vectors (K, nstate)."""
        qpos, qvel = self._fields["qpos"].start, self._fields["qvel"].start
        return _tray_states(vectors[:, qpos : qpos + 5], vectors[:, qvel : qvel + 5])

    def _restore(self, worlds: np.ndarray, states: np.ndarray) -> None:
        """Write integration states (M, nstate) into the worlds' rows: the fields a step changes."""
        for name, place in self._fields.items():
            view = self.batch.bind(name)
            view[worlds] = states[:, place].reshape((len(worlds), *view.shape[1:]))

    def data(self, world: int) -> mujoco.MjData:
        """World ``world``'s simulation as an ``MjData`` (a copy, with its derived fields computed: to draw it)."""
        data = self.batch.get_data(world)
        mujoco.mj_forward(self.model, data)
        return data
