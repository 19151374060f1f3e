"""The twin's Motive scene: whole states only, and frame times by which no frame shows motion faster than the plant's.

The lab tests under load rely on both: a stalled plant that catches up in one step, stamped by the stand-in's
clock, showed 40 ms of motion in 8 ms, which ``RealTray`` refuses as a jump no tray can make.
"""

from __future__ import annotations

import multiprocessing
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.standins.twin import FIELDS, SEQUENCE, SIM_TIME, TwinScene, _attach, publish, shared_state


@pytest.fixture
def memory():
    memory = shared_state()
    yield memory
    memory.close()
    memory.unlink()


def _plant_time(memory, t: float) -> None:
    _, shared = _attach(memory.name)
    state = shared[:SEQUENCE].copy()
    state[SIM_TIME] = t
    publish(shared, state.tolist())


# One step of the world: the plant's time moves on (by a step, or not at all, or starts again at 0: a new
# plant), and the stand-in's clock moves on by a frame, give or take.
steps = st.lists(
    st.tuples(st.sampled_from(["moves", "stalls", "new plant"]), st.floats(0.0005, 0.08), st.floats(1e-6, 0.05)),
    min_size=1,
    max_size=60,
)


@settings(max_examples=200, deadline=None, database=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(steps)
def test_frame_times_go_on_by_the_plant_while_it_moves_and_by_the_clock_while_it_stands(memory, steps):
    scene, plant, now = TwinScene(memory.name), 1.0, 10.0
    _plant_time(memory, plant)
    scene(now)
    last = scene.frame_time(now)
    assert last == now, "the first frame is stamped by the clock"
    for what, plant_step, clock_step in steps:
        plant = plant + plant_step if what == "moves" else 0.0 if what == "new plant" else plant
        now += clock_step
        _plant_time(memory, plant)
        scene(now)
        stamp = scene.frame_time(now)
        assert stamp > last, "Motive's frame time always advances"
        expected = plant_step if what == "moves" else clock_step
        assert stamp - last == pytest.approx(expected, rel=1e-9, abs=1e-12)
        last = stamp


def _writer(name: str, stop) -> None:
    _, shared = _attach(name)
    k = 0.0
    while not stop.is_set():
        k += 1.0
        publish(shared, [k] * SEQUENCE)


def test_the_scene_reads_whole_states_while_another_process_writes(memory):
    context = multiprocessing.get_context("spawn")
    stop = context.Event()
    writer = context.Process(target=_writer, args=(memory.name, stop), daemon=True)
    writer.start()
    try:
        scene, seen = TwinScene(memory.name), set()
        deadline = time.monotonic() + 60
        while len(seen) < 2000 and time.monotonic() < deadline:
            values = scene._read()
            assert len(set(values[:SEQUENCE])) == 1, f"a state half of one write and half of another: {values}"
            seen.add(values[0])
        assert len(seen) >= 2000, "the writer wrote while the scene read"
    finally:
        stop.set()
        writer.join(10)


def test_a_plant_that_died_mid_write_leaves_the_scene_streaming(memory):
    _, shared = _attach(memory.name)
    shared[:] = np.arange(FIELDS, dtype=float)
    shared[SEQUENCE] = 7.0  # odd: the writer stopped between its two counts
    started = time.monotonic()
    bodies = TwinScene(memory.name)(0.0)
    assert len(bodies) == 4
    assert time.monotonic() - started < 5.0, "the scene gave up waiting for a dead writer"
