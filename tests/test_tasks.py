"""The benchmark's tasks: each version's numbers pinned, each solvable by two experts and not by one alone."""

import importlib
import json
import pkgutil
from pathlib import Path

import numpy as np
import pytest

import coplay
import coplay.tasks
from coplay.core.config import config_to_dict
from coplay.core.errors import ConfigError
from coplay.play import run_trials
from coplay.tasks import TASKS, get_task
from partners import Zero
from partners.scripted import ScriptedHuman

PINNED = json.loads((Path(__file__).parent / "data" / "tasks_v1.json").read_text())
TRIALS = 15  # five from each start corner


def test_every_task_version_keeps_its_numbers():
    # A registered task never changes: new numbers are a new version (add it to tasks_v1.json, never edit one).
    assert set(PINNED) <= set(TASKS), f"tasks removed: {sorted(set(PINNED) - set(TASKS))}"
    for task_id, task in TASKS.items():
        assert task_id in PINNED, f"{task_id} is not pinned in tests/data/tasks_v1.json"
        assert config_to_dict(task.config) == PINNED[task_id], f"{task_id}'s config changed: make a new version"


def test_the_tasks_include_the_presets_sensor_noise_and_two_layouts():
    for task_id in ("maze-paper-v1", "maze-authors-v1", "maze-latency-v1", "maze-solid-ball-v1"):
        preset = task_id.removeprefix("maze-").removesuffix("-v1")
        assert get_task(task_id).config == coplay.preset(preset)
    noisy = get_task("maze-sensor-noise-v1").config
    assert noisy.sensor_position_noise > 0 and noisy.sensor_dropout > 0
    paper = coplay.preset("paper")
    assert get_task("maze-narrow-v1").config.walls != paper.walls
    assert get_task("maze-goal-corner-v1").config.goal_position != paper.goal_position


def test_each_task_has_its_pettingzoo_style_module():
    modules = {m.name for m in pkgutil.iter_modules(coplay.tasks.__path__)} - {"registry"}
    assert modules == {task.module.rsplit(".", 1)[1] for task in TASKS.values()}
    for task in TASKS.values():
        module = importlib.import_module(task.module)
        env = module.parallel_env()
        assert env.config == task.config
        assert module.TASK is task


def test_make_env_builds_the_task_and_refuses_what_would_change_it():
    env = coplay.make_env("maze-narrow-v1", render_mode="rgb_array")
    assert env.config.inner_opening == 0.075 and env.render_mode == "rgb_array"
    with pytest.raises(ConfigError, match="brings its own maze"):
        coplay.make_env("maze-paper-v1", preset="latency")


@pytest.mark.parametrize("name", ["maze-papr-v1", "maze-paper", "paper"])
def test_an_unknown_task_names_the_known_ones(name):
    with pytest.raises(ConfigError, match="known: maze-paper-v1, ") as error:
        get_task(name)
    if name == "maze-paper":
        assert "tasks have versions: maze-paper-v1" in str(error.value)


def test_a_task_with_numbers_the_maze_refuses_is_refused():
    with pytest.raises(ConfigError, match="sensor_dropout"):
        coplay.tasks.Task("maze-bad", 1, "", {"sensor_dropout": 1.0})
    with pytest.raises(ConfigError, match="off the tray"):
        coplay.tasks.Task("maze-bad", 1, "", {"goal_position": (0.3, 0.0)})


def rate(env, partners):
    return np.mean([r.success for r in run_trials(env, partners, TRIALS, seed=1)])


@pytest.mark.parametrize("task_id", list(TASKS))
def test_two_experts_solve_each_task_and_one_alone_does_not(task_id):
    env = coplay.make_env(task_id)
    config = env.config
    together = rate(env, {seat: ScriptedHuman("expert", config=config) for seat in coplay.SEATS})
    # Measured once with 30 trials, seed 1 (the test plays TRIALS): 100% on every task but maze-latency-v1,
    # 23% there (the paper's worst case).
    assert together >= (0.1 if task_id == "maze-latency-v1" else 0.9)
    for solo, other in (coplay.SEATS, coplay.SEATS[::-1]):
        alone = rate(env, {solo: ScriptedHuman("expert", config=config), other: Zero()})
        assert alone == 0.0, f"{solo} alone reached the goal of {task_id}"


def test_a_preset_is_a_task_by_its_short_name_and_either_names_the_maze():
    """--preset and --task are one table (coplay.core.config.MAZES): no preset repeats a task's fields."""
    from coplay.core.config import PRESETS, preset
    from coplay.tasks import TASKS

    assert {"paper", "authors", "latency", "solid-ball"} <= set(PRESETS)
    for task_id, task in TASKS.items():
        assert preset(task_id) == task.config
        assert preset(task.name.removeprefix("maze-")) == task.config  # one version each today: the latest
    with pytest.raises(ConfigError, match="maze-latency-v1"):
        preset("no-such-maze")
