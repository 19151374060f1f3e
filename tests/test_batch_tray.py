"""The frame's rules on arrays of N worlds give the bits they give on one world's floats, and BatchTray steps
N trays on mujoco.batch exactly as N MujocoTrays step."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coplay import MazeConfig, preset
from coplay.env.maze import trial_end
from coplay.physics.batch_tray import BatchTray
from coplay.physics.limits import safe_rate
from coplay.physics.mujoco_tray import MujocoTray, steps_clear_of_goal, tray_frame
from coplay.physics.numbers import ARRAYS
from coplay.physics.tray import captured

CONFIG = MazeConfig()
# Any float a boundary can carry, NaN and the infinities among them, and the numbers the tray lives among.
ANY = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-4, 4),
    st.sampled_from([0.0, -0.0, CONFIG.limits.max_angle, -CONFIG.limits.max_rate]),
)
COLUMNS = st.integers(1, 12).flatmap(lambda n: st.lists(st.lists(ANY, min_size=n, max_size=n), min_size=5, max_size=5))


def same_bits(array: np.ndarray, floats: list) -> bool:
    """Equal element for element, NaN where NaN (``-0.0`` and ``0.0`` are one number to every rule)."""
    wanted = np.array(floats, dtype=array.dtype)
    return bool(np.all((array == wanted) | (np.isnan(array) & np.isnan(wanted))))


@settings(max_examples=300, deadline=None)
@given(COLUMNS, st.sampled_from([0.02, 0.2]))
def test_the_governor_on_arrays_is_the_governor_on_each_float(columns: list, duration: float) -> None:
    angle, rate, command, _, _ = (np.array(c) for c in columns)
    with np.errstate(all="ignore"):
        cut = safe_rate(angle, rate, command, duration, CONFIG.limits, numbers=ARRAYS)
    each = [safe_rate(a, r, c, duration, CONFIG.limits) for a, r, c in zip(*columns[:3], strict=True)]
    assert same_bits(cut, each)
    assert np.all(np.isfinite(cut)), "finite or stop: a NaN or infinite input gives a finite command"


@settings(max_examples=300, deadline=None)
@given(COLUMNS)
def test_the_goal_rules_and_the_tray_frame_on_arrays_are_those_on_each_float(columns: list) -> None:
    x, y, xd, yd, z = (np.array(c) for c in columns)
    finite = [np.clip(np.nan_to_num(c), -0.3, 0.3) for c in (x, y, xd, yd)]  # the goal watch sees real states
    clear = steps_clear_of_goal(CONFIG, *finite, ARRAYS)
    assert clear.tolist() == [steps_clear_of_goal(CONFIG, *v) for v in zip(*(f.tolist() for f in finite), strict=True)]
    with np.errstate(all="ignore"):
        caught = captured(CONFIG, x, y, xd, yd)
        for i in range(len(x)):
            assert caught[i] == captured(CONFIG, float(x[i]), float(y[i]), float(xd[i]), float(yd[i]))
    # MuJoCo's qpos and qvel are finite (a simulation that is not stops): any finite ones.
    q = [*finite, np.clip(np.nan_to_num(z), -50, 50)]
    frame = tray_frame(*q, *q[::-1], ARRAYS)
    for i in range(len(x)):
        one = tray_frame(*(float(v[i]) for v in (*q, *q[::-1])))
        assert all(same_bits(np.array([column[i]]), [value]) for column, value in zip(frame, one, strict=True))


@settings(max_examples=200, deadline=None)
@given(COLUMNS)
def test_a_state_that_is_not_finite_is_watched_at_every_step_on_floats_and_arrays(columns: list) -> None:
    x, y, xd, yd, _ = (np.array(c) for c in columns)
    with np.errstate(all="ignore"):
        clear = steps_clear_of_goal(CONFIG, x, y, xd, yd, ARRAYS)
    for i in range(len(x)):
        one = steps_clear_of_goal(CONFIG, float(x[i]), float(y[i]), float(xd[i]), float(yd[i]))
        assert clear[i] == one >= 0
        if not np.isfinite([x[i], y[i], xd[i], yd[i]]).all():
            assert one == 0


@given(st.lists(st.tuples(st.booleans(), st.integers(0, 250)), min_size=1, max_size=20))
def test_the_end_of_a_trial_on_arrays_is_the_end_on_each_world(worlds: list) -> None:
    in_goal, frame = (np.array(c) for c in zip(*worlds, strict=True))
    success, truncated = trial_end(in_goal, False, frame, 200, ARRAYS)
    assert [(bool(s), bool(t)) for s, t in zip(success, truncated, strict=True)] == [
        trial_end(g, False, f, 200) for g, f in worlds
    ]


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("name", ["paper", "latency", "solid-ball"])
def test_batched_trays_step_what_separate_trays_step_bit_for_bit(name: str, threads: int) -> None:
    """Random rates, beyond the limits too, from every start: state, goal, applied and limited rates equal."""
    config = preset(name)
    n = 6
    batch = BatchTray(config, n, threads=threads)
    singles = [MujocoTray(config) for _ in range(n)]
    starts = [np.array([*config.starts[i % len(config.starts)], 0, 0, 0, 0, 0, 0.0]) for i in range(n)]
    gx, gy = config.goal_position
    starts[1] = np.array([gx + 0.04, gy - 0.03, -0.05, 0.04, 0, 0, 0, 0])  # near the goal: the watch's short steps
    starts[4] = np.array([gx - 0.05, gy + 0.02, 0.1, 0.0, 0, 0, 0, 0])
    batch.reset(np.arange(n), starts)
    for tray, start in zip(singles, starts, strict=True):
        tray.reset(start)
    restored = []
    restore = batch._restore
    batch._restore = lambda worlds, states: (restored.append(len(worlds)), restore(worlds, states))  # type: ignore[method-assign]
    rng = np.random.default_rng(threads)
    caught = 0
    for frame in range(120):
        some = np.flatnonzero(rng.random(n) < 0.8)  # a few worlds sit out each frame
        rates = rng.uniform(-3, 3, (len(some), 2))
        result = batch.apply(some, rates[:, 0], rates[:, 1])
        for k, i in enumerate(some):
            one = singles[i].apply(*rates[k])
            assert np.array_equal(np.array(one.state), batch.state[i]), (frame, i)
            assert one.in_goal == result.in_goal[k]
            assert tuple(one.applied) == tuple(result.applied[k]) and tuple(one.limited) == tuple(result.limited[k])
        caught += int(result.in_goal.sum())
    assert caught, "the goal watch was exercised"
    assert restored, "worlds caught within a frame were put back in their state at the catch, and played on"
    assert math.isclose(batch.data(0).qpos[0], batch.state[0][4]), "a world's MjData is its state"


def test_bad_sizes_are_refused() -> None:
    with pytest.raises(ValueError, match="n must be a positive int"):
        BatchTray(CONFIG, 0)
    with pytest.raises(ValueError, match="threads must be a positive int"):
        BatchTray(CONFIG, 2, threads=True)
