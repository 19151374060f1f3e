"""Figures over participants: the co-learning curve and the score-against-correlation relation."""

import numpy as np
import pandas as pd
import pytest

from coplay.analysis.curves import colearning_curve, fit, plot_colearning_curve, plot_relation, relation


def history(wins):
    return [{"kind": "train", "success": w} for w in wins] + [{"kind": "test", "success": True}]


def test_colearning_curve_is_the_mean_and_sem_over_participants(tmp_path):
    curve = colearning_curve({"P1": history([0] * 10 + [1] * 10), "P2": history([1] * 10 + [1] * 5)})
    assert curve["block"].tolist() == [1, 2] and curve["n"].tolist() == [2, 2]
    assert curve["mean_success"].tolist() == [0.5, 1.0]
    assert curve["sem"].iloc[0] == pytest.approx(0.5) and curve["sem"].iloc[1] == 0.0
    assert plot_colearning_curve(curve, tmp_path / "c.png").stat().st_size > 5_000


def test_relation_pairs_scores_with_correlations_to_the_own_agent(tmp_path):
    names = ["own1", "own2", "x", "y"]
    corr = pd.DataFrame(np.eye(4), index=names, columns=names)
    corr.loc["own1", "x"] = corr.loc["x", "own1"] = 0.8
    corr.loc["own1", "y"] = corr.loc["y", "own1"] = 0.1
    corr.loc["own2", "x"] = corr.loc["x", "own2"] = 0.2
    corr.loc["own2", "y"] = corr.loc["y", "own2"] = 0.6
    trials = [("P1", "own1", 170), ("P1", "x", 150), ("P1", "x", 160), ("P1", "y", 40)]
    trials += [("P2", "x", 60), ("P2", "y", 140)]
    crossplay = pd.DataFrame(trials, columns=["partner", "agent", "score"])
    points = relation(crossplay, corr, {"P1": "own1", "P2": "own2"})
    got = {(r.participant, r.agent): (r.correlation, r.mean_score) for r in points.itertuples()}
    assert got == {
        ("P1", "x"): (0.8, 155.0), ("P1", "y"): (0.1, 40.0), ("P2", "x"): (0.2, 60.0), ("P2", "y"): (0.6, 140.0),
    }  # fmt: skip
    slope, _, r = fit(points)
    assert slope > 0 and r == pytest.approx(np.corrcoef([0.8, 0.1, 0.2, 0.6], [155, 40, 60, 140])[0, 1])
    assert plot_relation(points, tmp_path / "r.png").stat().st_size > 5_000
    with pytest.raises(ValueError, match=r"own agents \['ghost'\]"):
        relation(crossplay, corr, {"P1": "ghost"})


def test_agent_vs_expert_takes_the_last_test_of_each_kind(tmp_path):
    from coplay.analysis.curves import agent_vs_expert, plot_agent_vs_expert

    def test(step, agent, score):
        return {"kind": "test", "step": step, "agent": agent, "score": score, "success": score > 0}

    history = [{"kind": "train", "step": 0, "agent": "learner", "score": 0, "success": False}]
    history += [test(1, "learner", 10), test(1, "learner", 20), test(3, "learner", 100), test(3, "learner", 120)]
    history += [test(4, "scripted:expert", 150), test(4, "scripted:expert", 170)]
    table = agent_vs_expert({"S1": history, "S2": history[:5]})
    got = {(r.participant, r.with_): (r.mean_score, r.n) for r in table.rename(columns={"with": "with_"}).itertuples()}
    assert got == {("S1", "learner"): (110.0, 2), ("S1", "scripted:expert"): (160.0, 2), ("S2", "learner"): (110.0, 2)}
    assert table["sem"].iloc[0] == pytest.approx(10.0)
    assert plot_agent_vs_expert(table, tmp_path / "g.png").stat().st_size > 5_000


def test_coplay_curves_reads_training_runs_and_recordings(tmp_path, capsys):
    from coplay.cli import main
    from coplay.play import recording

    recorded = tmp_path / "session"
    assert main(["play", "--trials", "4", "--record", str(recorded), "--no-render", "--out", str(tmp_path)]) == 0
    run = tmp_path / "run"
    run.mkdir()
    rows = [{"kind": "train", "step": 0, "agent": "learner", "success": w, "score": 150.0 * w} for w in (0, 0, 1, 1)]
    rows += [{"kind": "test", "step": 1, "agent": "learner", "success": 1, "score": 160.0, "agent_frames": 400}] * 2
    pd.DataFrame(rows).to_csv(run / "trials.csv", index=False)
    assert main(["curves", f"human={recorded}", str(run), "--block", "2", "--out", str(tmp_path / "c")]) == 0
    blocks = pd.read_csv(tmp_path / "c" / "blocks.csv")
    assert blocks[blocks["source"] == "run"]["success"].tolist() == [0.0, 1.0]
    wins = [bool(t.entry["success"]) for t in recording.load(recorded).trials]
    expected = [np.mean(wins[:2]), np.mean(wins[2:])]
    assert blocks[blocks["source"] == "human"]["success"].tolist() == expected
    curve = pd.read_csv(tmp_path / "c" / "colearning_curve.csv")
    assert curve["mean_success"].tolist() == pytest.approx([expected[0] / 2, (expected[1] + 1) / 2])
    assert curve["n"].tolist() == [2, 2]
    for figure in ("colearning_curve.png", "test_curves.png"):
        assert (tmp_path / "c" / figure).stat().st_size > 5_000
    assert main(["curves", str(tmp_path), "--out", str(tmp_path / "d")]) == 2
    assert "neither a training run (trials.csv) nor a recording" in capsys.readouterr().err
