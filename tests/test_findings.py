"""The paper's findings judged on study files: each rule holds, fails, or has nothing to judge, as its figures say."""

from __future__ import annotations

import importlib.util
import json
import tomllib
from pathlib import Path

import pandas as pd
import pytest

from coplay.analysis.findings import FINDINGS, Study, findings_table, study_findings
from coplay.analysis.study_config import load_study_config, parse_study_config
from coplay.core.errors import ConfigError, FileError


def last_test(successes, *, agent="learner", step=5):
    """A trial history whose last test (at ``step``) has these successes."""
    return [{"kind": "test", "step": step, "trial": k, "score": 150.0 if s else 0.0, "success": s, "agent": agent,
             "agent_frames": 100 * step} for k, s in enumerate(successes)]  # fmt: skip


def training(blocks):
    """Training trials in 10-trial blocks with these success rates."""
    rows = []
    for b, rate in enumerate(blocks):
        wins = round(10 * rate)
        rows += [
            {"kind": "train", "step": b, "trial": 10 * b + k, "score": 1.0, "success": k < wins} for k in range(10)
        ]
    return rows


def crossplay(own_last, others, *, own_success=None):
    """Cross-play rows: each participant's own agent first and last and four test agents, one trial each."""
    rows = []
    for p, score in own_last.items():
        success = (own_success or {}).get(p, True)
        rows.append({"partner": p, "agent": p, "role": "own-first", "score": score, "success": success})
        for agent, other in others.items():
            rows.append({"partner": p, "agent": agent, "role": "other", "score": other, "success": True})
        rows.append({"partner": p, "agent": p, "role": "own-last", "score": score, "success": success})
    return pd.DataFrame(rows)


def study(**changes):
    histories = {"pilot": last_test([True] * 9 + [False]), "pretrained": last_test([True] * 8 + [False] * 2)}
    parts = {"pilot": "pilot", "pretrained": "pretrained"}
    for k in range(10):  # five of ten worse with their agent than with the expert in its seat
        mine, expert = (100.0, 150.0) if k < 5 else (150.0, 100.0)
        name = f"S{k + 1}"
        histories[name] = [
            {"kind": "test", "step": 3, "trial": 0, "score": mine, "success": True, "agent": "learner"},
            {"kind": "test", "step": 3, "trial": 0, "score": expert, "success": True, "agent": "scripted:expert"},
        ]
        parts[name] = "pilot_group"
    for p in ("P1", "P2"):
        histories[p], parts[p] = training([0.2, 0.5, 0.8, 0.9, 0.9, 0.95]), "co_learning"
    others = {"S1": 120.0, "S5": 130.0, "S7": 140.0, "expert": 160.0}
    rows = crossplay({"P1": 170.0, "P2": 20.0, "P3": 165.0}, others, own_success={"P2": False})
    agents = ["P1", "P2", "P3", "S1", "S5", "S7", "expert"]
    correlation = pd.DataFrame(0.1, index=agents, columns=agents)
    correlation.loc[["P1", "P2", "P3"], ["S1", "S5", "S7", "expert"]] = [0.1, 0.2, 0.3, 0.4]  # closer plays better
    fields = {"name": "s0", "histories": histories, "parts": parts, "crossplay": rows, "correlation": correlation}
    return Study(**{**fields, **changes})


def judged(s):
    return {f.key: f.holds for f in (finding(s) for finding in FINDINGS)}


def test_every_finding_holds_where_its_figures_say_so():
    assert judged(study()) == dict.fromkeys(judged(study()), True)


def test_each_rule_fails_when_its_figures_do_not_hold():
    base = study()
    flat = {p: training([0.5] * 6) for p in ("P1", "P2")}
    assert judged(study(histories={**base.histories, **flat}))["colearning_rises"] is False
    just = {p: training([0.8, 0.9, 1.0, 1.0, 1.0, 1.0]) for p in ("P1", "P2")}  # 1.0 - 0.8 < 0.2 in floats
    assert judged(study(histories={**base.histories, **just}))["colearning_rises"] is True, "20 points is a rise"
    short = {p: training([0.8, 0.9, 0.9, 0.9, 0.9, 0.9]) for p in ("P1", "P2")}
    assert judged(study(histories={**base.histories, **short}))["colearning_rises"] is False
    wobbly = {p: training([0.2, 0.5, 0.9, 0.3, 0.9, 0.4]) for p in ("P1", "P2")}
    assert judged(study(histories={**base.histories, **wobbly}))["colearning_plateaus"] is False
    assert (
        judged(study(histories={**base.histories, "pretrained": last_test([False] * 10)}))["pretrained_plays"] is False
    )
    assert (
        judged(study(histories={**base.histories, "pilot": last_test([True] * 7 + [False] * 3)}))["pilot_learns"]
        is False
    )

    better = {f"S{k}": [dict(r, score=200.0) if r["agent"] == "learner" else r for r in base.histories[f"S{k}"]]
              for k in (1, 2, 3)}  # fmt: skip
    assert judged(study(histories={**base.histories, **better}))["pilot_group_half_worse"] is False  # 2 of 10

    rows = crossplay({"P1": 170.0, "P2": 20.0, "P3": 165.0}, {"S1": 120.0, "S5": 130.0, "S7": 100.0, "expert": 160.0},
                     own_success={"P2": False})  # fmt: skip
    assert judged(study(crossplay=rows))["s7_above_s1_s5"] is False
    rows = crossplay({"P1": 170.0, "P2": 20.0, "P3": 165.0}, {"S1": 120.0, "S5": 130.0, "S7": 170.0, "expert": 160.0},
                     own_success={"P2": False})  # fmt: skip
    assert judged(study(crossplay=rows))["expert_agent_best"] is False

    everyone_well = crossplay({"P1": 170.0, "P2": 165.0}, {"S1": 120.0, "S5": 130.0, "S7": 140.0, "expert": 160.0})
    found = judged(study(crossplay=everyone_well))
    assert found["participants_divide"] is False
    assert found["weak_helped_by_others"] is None, "no weak participant: nothing to judge, not a pass"

    helpless = crossplay({"P1": 170.0, "P2": 20.0, "P3": 165.0}, {"S1": 10.0, "S5": 10.0, "S7": 10.0, "expert": 10.0},
                         own_success={"P2": False})  # fmt: skip
    assert judged(study(crossplay=helpless))["weak_helped_by_others"] is False
    assert judged(study(crossplay=helpless))["own_agent_best"] is True  # 170, 20 and 165 all above 10

    falling = base.correlation.copy()
    falling.loc[["P1", "P2", "P3"], ["S1", "S5", "S7", "expert"]] = [0.4, 0.3, 0.2, 0.1]
    assert judged(study(correlation=falling))["score_follows_correlation"] is False


def test_a_study_without_a_part_has_nothing_to_judge_there():
    found = judged(study(histories={}, parts={}, crossplay=None, correlation=None))
    assert set(found.values()) == {None}


def test_a_finding_is_reproduced_only_where_it_holds_in_every_study(tmp_path):
    folders = []
    for name, pilot in (("s0", [True] * 10), ("s1", [False] * 10)):
        folder = tmp_path / name
        (folder / "pilot").mkdir(parents=True)
        pd.DataFrame(last_test(pilot)).to_csv(folder / "pilot" / "trials.csv", index=False)
        run = {"folder": "pilot", "protocol": "pilot", "partner": "scripted:expert", "seed": 1, "start_from": None}
        (folder / "study.json").write_text(json.dumps({"agents": {"pilot": run}}))
        folders.append(folder)
    assert [f.holds for f in study_findings(folders[0])][:1] == [True]
    table, rows = findings_table(folders)
    pilot = next(r for r in rows if r["key"] == "pilot_learns")
    assert pilot["reproduced"] is False and pilot["studies"]["s0"]["holds"] is True
    assert next(r for r in rows if r["key"] == "expert_agent_best")["reproduced"] is None
    assert "| s0 | s1 | reproduced in all |" in table and "last test 100%" in table and "last test 0%" in table
    _, rows = findings_table(folders[:1])
    assert next(r for r in rows if r["key"] == "pilot_learns")["reproduced"] is True


def test_what_is_not_a_study_is_refused_naming_the_file(tmp_path):
    with pytest.raises(FileError, match="study.json"):
        study_findings(tmp_path)
    (tmp_path / "study.json").write_text("[1, 2]")
    with pytest.raises(FileError, match="agents"):
        study_findings(tmp_path)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "a").mkdir()
    with pytest.raises(ConfigError, match="different names"):
        findings_table([tmp_path / "a", tmp_path / "b" / "a"])


def _tool():
    spec = importlib.util.spec_from_file_location("study_seeds", Path(__file__).parents[1] / "tools" / "study_seeds.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("config", ["paper", "paper-adaptive"])
def test_the_seeded_study_is_the_shipped_one_but_its_seeds_and_learner(config):
    shipped = load_study_config(config)
    name, text = _tool().seeded_config(config, 2, "robust")
    seeded = parse_study_config(tomllib.loads(text), name, text)
    assert name == f"{config}-robust-s2" and seeded.name == name
    assert seeded.seed == 2 and seeded.crossplay["seed"] == 2 and seeded.learner == "robust"
    assert [r.agent for r in seeded.runs] == [r.agent for r in shipped.runs]
    assert [r.partner for r in seeded.runs] == [r.partner for r in shipped.runs]
    assert all(a.seed != b.seed for a, b in zip(seeded.runs, shipped.runs, strict=True)), "another seed, other runs"
