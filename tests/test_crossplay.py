"""Cross-play: every agent with every partner, agents shuffled per partner from a recorded seed."""

import json

import pandas as pd
import pytest

from coplay.analysis.crossplay import crossplay, schedule
from coplay.cli import main
from partners import make_partner

AGENTS = ["a", "b", "c", "d", "e"]


def test_orders_are_shuffled_per_partner_and_reproducible_from_the_seed():
    blocks = schedule(AGENTS, ["p", "q", "r"], seat="tilt_x", seed=11)
    orders = {p: [b.agent for b in blocks if b.partner == p] for p in "pqr"}
    assert all(sorted(order) == AGENTS for order in orders.values()), "each partner meets each agent once"
    assert len({tuple(order) for order in orders.values()}) > 1, "the order differs between partners"
    assert schedule(AGENTS, ["p", "q", "r"], seat="tilt_x", seed=11) == blocks
    assert schedule(AGENTS, ["p", "q", "r"], seat="tilt_x", seed=12) != blocks
    given = schedule(AGENTS, ["p"], seat="tilt_y", seed=11, order="given")
    assert [b.agent for b in given] == AGENTS and {b.seat for b in given} == {"tilt_y"}
    swapped = schedule(AGENTS, ["p"], seat="tilt_x", seed=11, swap=True)
    assert [b.seat for b in swapped] == ["tilt_x", "tilt_y"] * len(AGENTS)
    with pytest.raises(ValueError, match="order must be one of"):
        schedule(AGENTS, ["p"], seat="tilt_x", seed=0, order="sorted")


def test_own_agent_comes_first_and_last_with_the_unowned_agents_shuffled_between():
    agents = ["mine_p", "mine_q", *AGENTS]
    blocks = schedule(agents, ["p", "q", "r"], seat="tilt_x", seed=3, own={"p": "mine_p", "q": "mine_q"})
    for partner, mine in (("p", "mine_p"), ("q", "mine_q")):
        played = [b for b in blocks if b.partner == partner]
        assert [b.agent for b in played[:: len(played) - 1]] == [mine, mine]
        assert [b.role for b in played] == ["own-first", *["other"] * len(AGENTS), "own-last"]
        assert sorted(b.agent for b in played[1:-1]) == AGENTS, "nobody else's own agent"
        assert [b.position for b in played] == list(range(len(AGENTS) + 2))
        assert played[0].seed != played[-1].seed, "the second block with the own agent is not a replay of the first"
    assert sorted(b.agent for b in blocks if b.partner == "r") == sorted(agents), "no own agent: meets them all"
    middles = {tuple(b.agent for b in blocks if b.partner == p and b.role == "other") for p in "pq"}
    assert len(middles) == 2, "shuffled per partner"
    assert schedule(agents, ["p", "q", "r"], seat="tilt_x", seed=3, own={"p": "mine_p", "q": "mine_q"}) == blocks
    with pytest.raises(ValueError, match="not in the cross-play: \\['nobody'\\]"):
        schedule(agents, ["p"], seat="tilt_x", seed=3, own={"nobody": "mine_p"})
    with pytest.raises(ValueError, match="no others"):
        schedule(["a"], ["p"], seat="tilt_x", seed=3, own={"p": "a"})


def test_crossplay_plays_every_pairing_reproducibly():
    def maker(spec):
        return lambda seat: make_partner(spec, seat=seat)

    agents = {"expert": maker("scripted:expert"), "zero": maker("zero")}
    partners = {"S1": maker("scripted:S1"), "P2": maker("scripted:P2")}
    rows = crossplay(agents, partners, trials=3, seed=5)
    assert len(rows) == 2 * 2 * 3
    frame = pd.DataFrame(rows)
    by_agent = frame.groupby("agent")["success"].mean()
    assert by_agent["expert"] > by_agent["zero"] == 0, "the game needs both players"
    assert crossplay(agents, partners, trials=3, seed=5) == rows


def test_coplay_crossplay_writes_tables_figures_and_its_seed(tmp_path, capsys):
    out = tmp_path / "cp"
    argv = ["crossplay", "--agents", "scripted:expert", "still=zero", "--partners", "scripted:S4", "--trials", "2"]
    assert main([*argv, "--seed", "9", "--out", str(out)]) == 0
    summary = pd.read_csv(out / "summary.csv")
    assert set(summary["agent"]) == {"scripted:expert", "still"} and (summary["n"] == 2).all()
    assert {"success_rate", "mean_score", "score_sem"} <= set(summary.columns)
    settings = json.loads((out / "settings.json").read_text())
    assert settings["seed"] == 9 and sorted(settings["orders"]["scripted:S4"]) == ["scripted:expert", "still"]
    for png in ("heatmap.png", "boxplot.png"):
        assert (out / png).stat().st_size > 5_000
    assert main([*argv, "--out", str(tmp_path / "drawn")]) == 0, "without --seed one is drawn"
    assert isinstance(json.loads((tmp_path / "drawn" / "settings.json").read_text())["seed"], int)
    assert main(["crossplay", "--agents", "wizard", "--partners", "zero", "--out", str(out)]) == 2
    assert "unknown partner kind 'wizard'" in capsys.readouterr().err

    own = tmp_path / "own"
    argv = ["crossplay", "--agents", "mine=scripted:S4", "scripted:expert", "still=zero", "--partners", "scripted:S4"]
    assert main([*argv, "--own", "scripted:S4=mine", "--trials", "2", "--seed", "1", "--out", str(own)]) == 0
    agents = pd.read_csv(own / "agents.csv")
    assert list(agents["agent"])[:: len(agents) - 1] == ["own, first", "own, last"]
    assert set(agents["agent"]) == {"own, first", "own, last", "scripted:expert", "still"}
    assert (agents["partners"] == 1).all()
    assert json.loads((own / "settings.json").read_text())["own"] == {"scripted:S4": "mine"}
    assert main([*argv, "--own", "mine", "--out", str(own)]) == 2
    assert "--own takes PARTNER=AGENT" in capsys.readouterr().err
