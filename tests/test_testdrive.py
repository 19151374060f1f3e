"""The test-drive grid and the agent correlations built on it (SPEC item 6)."""

import json

import numpy as np
import pandas as pd
import pytest
import torch

from coplay.analysis.testdrive import GRID, GRID_SIZE, cell_correlation, correlation_matrix, drive, grid_states
from coplay.cli import main
from partners.learned import LearnedPartner
from trainers.checkpoint import save_checkpoint
from trainers.sac import SACTrainer


def test_the_grid_has_the_papers_count_and_spacings():
    states = grid_states()
    assert GRID_SIZE == len(states) == 1_265_625 == 9 * 9 * 5**6
    expected = [(-0.22, 0.22, 0.055, 9), (-0.22, 0.22, 0.055, 9)] + [(-0.6, 0.6, 0.3, 5)] * 2
    expected += [(-0.1, 0.1, 0.05, 5)] * 2 + [(-0.4, 0.4, 0.2, 5)] * 2
    code = np.zeros(len(states), np.int64)  # each row's place in the grid, its columns' value indices in mixed radix
    for column, (low, high, step, count) in enumerate(expected):
        values, index = np.unique(states[:, column], return_inverse=True)
        assert len(values) == count and values[0] == pytest.approx(low) and values[-1] == pytest.approx(high)
        np.testing.assert_allclose(np.diff(values), step, rtol=1e-5)
        code = code * count + index.ravel()
    assert len(np.unique(code)) == GRID_SIZE, "every combination once"  # one code per row: rows equal, codes equal
    assert [a.name for a in GRID][:2] == ["x", "y"] and (states[: 5**6, 0] == -0.22).all(), "x varies slowest"


def agent_file(path, seed, flip=False):
    torch.manual_seed(seed)
    trainer = SACTrainer(seat="tilt_x")
    if flip:  # negate the loc output: tanh(-loc) = -tanh(loc), the mirror agent
        last = trainer.learner.actor.module[0].module.body[-1]
        with torch.no_grad():
            last.weight[0].neg_()
            last.bias[0].neg_()
    return save_checkpoint(path, trainer, full=False)


def test_correlations_of_an_agent_with_itself_and_its_mirror(tmp_path):
    agent = LearnedPartner(agent_file(tmp_path / "a.pt", 0))
    mirror = LearnedPartner(agent_file(tmp_path / "m.pt", 0, flip=True))
    other = LearnedPartner(agent_file(tmp_path / "o.pt", 1))
    states = grid_states()
    actions = {"a": drive(agent, states), "m": drive(mirror, states), "o": drive(other, states)}
    np.testing.assert_allclose(actions["m"], -actions["a"], atol=1e-6)
    names, matrix = correlation_matrix(actions)
    assert names == ["a", "m", "o"]
    assert matrix[0, 0] == pytest.approx(1.0) and matrix[0, 1] == pytest.approx(-1.0)
    assert abs(matrix[0, 2]) < 0.99, "two differently initialised agents are not the same"
    cells = cell_correlation(actions["a"], actions["m"])
    assert cells.shape == (9, 9) and np.allclose(cells, -1.0)
    np.testing.assert_allclose(cell_correlation(actions["a"], actions["a"]), 1.0)
    one_obs = states[12345]
    assert drive(agent, states[12345:12346])[0] == pytest.approx(float(agent.act(one_obs)[0]), abs=1e-6)


def test_coplay_testdrive_writes_the_table_and_figures(tmp_path, capsys):
    a, b = agent_file(tmp_path / "a.pt", 0), agent_file(tmp_path / "b.pt", 0, flip=True)
    out = tmp_path / "drive"
    assert main(["testdrive", f"ref={a}", f"learned:{b}", "--out", str(out), "--reference", "ref"]) == 0
    assert "1,265,625 states in" in capsys.readouterr().out
    table = pd.read_csv(out / "correlation.csv", index_col=0)
    assert list(table.columns) == ["ref", f"{tmp_path.name}/b"]
    assert table.iloc[0, 1] == pytest.approx(-1.0)
    meta = json.loads((out / "grid.json").read_text())
    assert meta["states"] == 1_265_625 and [ax["count"] for ax in meta["axes"]] == [9, 9, 5, 5, 5, 5, 5, 5]
    assert meta["agents"]["ref"] == str(a)
    assert np.load(out / "actions.npz")["ref"].shape == (1_265_625,)
    for png in ("correlation.png", "spatial_correlation.png"):
        assert (out / png).stat().st_size > 10_000
    assert main(["testdrive", f"x={a}", f"x={b}", "--out", str(out)]) == 2
    assert "two agents are named 'x'" in capsys.readouterr().err
    assert main(["testdrive", str(tmp_path / "missing.pt"), "--out", str(out)]) == 2
    assert "no such checkpoint" in capsys.readouterr().err
