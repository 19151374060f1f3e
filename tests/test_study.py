"""coplay study: the whole study from a config, continued when run again, and its config checked up front."""

import json
import os
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from coplay.analysis.curves import colearning_curve, read_trials
from coplay.analysis.findings import FINDINGS, study_findings
from coplay.analysis.study_config import (
    StudyConfigError,
    config_path,
    load_study_config,
    parse_study_config,
    shipped,
)
from coplay.cli import main
from partners.registry import make_partner

# The alt text of each figure SPEC item 7 lists, and of the relation the issue asks for, as the report writes it.
FIGURES = {
    "the pilot's learning curve": "learning curve of pilot",
    "score with own agent vs with the expert": "score with the agent against with the expert",
    "box plots of participants with agents": "boxplot.png",
    "the correlation matrix": "correlation.png",
    "the spatial heat map": "spatial_correlation.png",
    "success per 10-trial block over participants": "co-learning curve",
    "score against correlation with the own agent": "cross-play score against test-drive correlation",
}


@pytest.mark.slow
def test_small_study_runs_every_part_continues_and_reports_every_figure(tmp_path, capsys):
    out = tmp_path / "study"
    assert main(["study", "--config", "small", "--out", str(out), "--no-progress"]) == 0
    study = json.loads((out / "study.json").read_text())
    config = load_study_config("small")
    assert set(study["runs"]) == set(config.agents()) == {"pilot", "S1", "S5", "S7", "expert", "pretrained", "P1", "P2"}
    assert {run["how"] for run in study["runs"].values()} == {"new"}
    assert {"training", "crossplay", "testdrive", "total"} <= set(study["seconds"])
    for run in config.runs:
        assert (out / run.folder / "agent-tilt_x.pt").is_file(), run.folder
        facts = json.loads((out / run.folder / "run.json").read_text())
        assert facts["seed"] == run.seed and facts["seats"]["tilt_y"] == run.partner
    co = json.loads((out / "co-learning" / "P1" / "run.json").read_text())
    assert co["protocol"] == "co-learning" and co["steps_done"] == co["steps"] == 2

    trials = pd.read_csv(out / "crossplay" / "trials.csv")
    for participant in ("P1", "P2"):
        mine = trials[trials["partner"] == participant].drop_duplicates("position").sort_values("position")
        assert list(mine["agent"]) == [participant, *mine["agent"][1:-1], participant]
        assert sorted(mine["agent"][1:-1]) == ["S1", "S5", "S7", "expert"], "nobody else's own agent"
    assert len(trials) == 2 * 6 * 2
    matrix = pd.read_csv(out / "testdrive" / "correlation.csv", index_col=0)
    assert list(matrix.index) == config.agents()

    check_reference(out, config)

    page = (out / "report.html").read_text()
    alts = re.findall(r'<img alt="([^"]*)" src="data:image/png;base64,[A-Za-z0-9+/=]{1000,}"', page)
    for figure, alt in FIGURES.items():
        assert any(alt in a for a in alts), f"{figure} is missing from the report"
    assert "The study" in page and "small.toml" in page
    assert "The paper&#x27;s findings in this study" in page or "The paper's findings in this study" in page
    found = {f.key: f for f in study_findings(out)}
    assert len(found) == len(FINDINGS)
    blocks = colearning_curve({p: read_trials(out / "co-learning" / p / "trials.csv") for p in ("P1", "P2")})
    assert found["colearning_rises"].measured == ", ".join(f"{100 * v:.0f}%" for v in blocks["mean_success"])
    expert = trials[(trials["agent"] == "expert")].groupby("partner")["score"].mean().mean()
    assert f"expert {expert:.1f}" in found["expert_agent_best"].measured

    capsys.readouterr()
    assert main(["study", "--config", "small", "--out", str(out), "--no-progress"]) == 0, "run again: it continues"
    again = json.loads((out / "study.json").read_text())
    assert {run["how"] for run in again["runs"].values()} == {"done"}, "finished runs are not run twice"
    assert pd.read_csv(out / "crossplay" / "trials.csv").equals(trials), "the same seeds give the same games"

    other = tmp_path / "other.toml"
    shipped_protocols = f'"{config_path("small").parent}/small/'
    other.write_text(config.text.replace('name = "small"', 'name = "other"').replace('"small/', shipped_protocols))
    assert main(["study", "--config", str(other), "--out", str(out), "--no-progress"]) == 2
    assert "holds a study of another config" in capsys.readouterr().err


REFERENCE = Path(__file__).parent / "data" / "small_study_reference.json"


def results(out, config):
    """What the small study measured: every trial's score in every run and in cross-play, the test-drive matrix."""
    runs = {run.agent: pd.read_csv(out / run.folder / "trials.csv")["score"].tolist() for run in config.runs}
    crossplay = pd.read_csv(out / "crossplay" / "trials.csv")["score"].tolist()
    matrix = pd.read_csv(out / "testdrive" / "correlation.csv", index_col=0).round(6).values.tolist()
    return {"runs": runs, "crossplay": crossplay, "testdrive_correlation": matrix}


def check_reference(out, config):
    """The small study's numbers equal the stored ones, measured with the pinned stack (tests/data).

    A release of MuJoCo, torch or TorchRL that changes the physics or the learning changes them: this fails and
    names the versions, rather than letting the README's figures drift. COPLAY_WRITE_REFERENCE=1 stores new ones
    (then re-measure the figures the README quotes).
    """
    measured = {"versions": json.loads((out / "study.json").read_text())["versions"], **results(out, config)}
    if os.environ.get("COPLAY_WRITE_REFERENCE"):
        REFERENCE.write_text(json.dumps(measured, indent=1) + "\n")
    stored = json.loads(REFERENCE.read_text())
    stack = {k: v for k, v in stored["versions"].items() if k != "coplay"}
    now = {k: measured["versions"][k] for k in stack}
    for key in ("runs", "crossplay", "testdrive_correlation"):
        assert measured[key] == stored[key], f"the small study's {key} changed; stack now {now}, reference {stack}"


def study(**parts):
    return {"pretrained": {"protocol": "pretrain"}, "co_learning": {"participants": ["P1", "P2"]}, **parts}


def test_the_shipped_studies_parse_and_name_the_paper_s_agents(capsys):
    assert {"paper", "small"} <= set(shipped())
    paper = load_study_config("paper")
    expected = ["pilot", *[f"S{k}" for k in range(1, 11)], "expert", "pretrained", *[f"P{k}" for k in range(1, 8)]]
    assert paper.agents() == expected
    assert paper.run("P3").start_from == "pretrained" and paper.run("P3").partner == "scripted:P3"
    assert paper.crossplay["agents"] == ["S1", "S5", "S7", "expert"] and paper.testdrive["reference"] == "pretrained"
    assert len({run.seed for run in paper.runs}) == len(paper.runs), "every run has its own seed"
    assert main(["study", "--show-config", "paper"]) == 0
    assert capsys.readouterr().out == paper.text


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"pilot": {}, "colour": "red"}, "unknown key\\(s\\) \\['colour'\\]"),
        ({"pilot": {"participant": "expert", "trials": 3}}, "\\[pilot\\]: unknown key\\(s\\) \\['trials'\\]"),
        ({"co_learning": {"participants": ["P1"]}}, "starts from the pre-trained agent"),
        ({"pilot_group": {"participants": ["S1", "S1"]}}, "two agents are named 'S1'"),
        ({"pilot_group": {"participants": []}}, "participants must be a non-empty list"),
        ({"pilot": {"protocol": "nowhere.toml"}}, "nowhere.toml"),
        (study(crossplay={"agents": ["S9"]}), "missing: \\['S9'\\]"),
        (study(testdrive={"reference": "nobody"}), "reference must be one of"),
        ({"seat": "tilt_z", "pilot": {}}, "seat must be one of"),
        ({"learner": "sturdy", "pilot": {}}, "learner must be one of \\['paper', 'robust'\\]"),
        ({"sac": {"learner": "robust"}, "pilot": {}}, "name the learner with"),
        ({}, "at least one training part"),
    ],
)
def test_a_bad_study_config_is_refused_naming_what_is_wrong(tmp_path, data, message):
    with pytest.raises(StudyConfigError if "nowhere" not in message else ValueError, match=message):
        parse_study_config(data, "my.toml", base=tmp_path)


def test_a_study_names_the_learner_of_its_untrained_runs():
    assert load_study_config("paper").learner == "paper"
    assert parse_study_config({**study(), "learner": "robust"}).learner == "robust"


def test_participants_may_be_any_partner_spec():
    config = parse_study_config(study(pilot_group={"participants": ["S1", "still=zero"]}))
    assert config.run("still").partner == "zero" and config.run("still").folder == "pilot-group/still"
    assert config.participants == {"P1": "scripted:P1", "P2": "scripted:P2"}


def test_personas_adaptive_makes_every_participant_with_an_adaptive_persona_adaptive():
    config = parse_study_config({**study(pilot_group={"participants": ["S1"]}), "personas": "adaptive"})
    assert config.participants == {"P1": "adaptive:P1", "P2": "adaptive:P2"}
    assert config.run("S1").partner == "scripted:S1", "S1 has no adaptive persona: it stays scripted"
    assert load_study_config("paper-adaptive").participants == {f"P{i}": f"adaptive:P{i}" for i in range(1, 8)}
    with pytest.raises(StudyConfigError, match="personas must be one of"):
        parse_study_config({**study(), "personas": "learning"})


def test_a_population_study_groups_a_part_s_runs_whose_first_trial_is_the_run_alone_s(tmp_path):
    """population = true: the pilot group's runs in lockstep, one learner for their updates; each run's first
    trial (before any update) is the one it plays alone, and its agent is an ordinary agent file."""
    # The small study's pilot-group protocol shrunk further (a trial, updates in lockstep, a trial and a test):
    # the first trial is played before any update, whatever the protocol's size.
    protocol = tmp_path / "pilot-group.toml"
    protocol.write_text(
        'name = "pilot-group"\nstart = "untrained"\nbuffer_size = 0\n[[steps]]\nkind = "train"\ntrials = 1\n'
        '[[steps]]\nkind = "offline"\nupdates = 50\n[[steps]]\nkind = "train"\ntrials = 1\n'
        '[[steps]]\nkind = "test"\ntrials = 1\n'
    )
    head = f'jobs = 2\ncompile = false\n[sac]\nreward_scale = 0.1\n[pilot_group]\nprotocol = "{protocol}"\n'
    together, alone = tmp_path / "together.toml", tmp_path / "alone.toml"
    together.write_text(f'name = "together"\npopulation = true\n{head}participants = ["S1", "S5"]\n')
    alone.write_text(f'name = "alone"\n{head}participants = ["S1"]\n')
    assert main(["study", "--config", str(together), "--out", str(tmp_path / "t"), "--no-progress"]) == 0
    assert main(["study", "--config", str(alone), "--out", str(tmp_path / "a"), "--no-progress"]) == 0
    facts = json.loads((tmp_path / "t" / "study.json").read_text())["runs"]
    assert {facts[p]["together_with"] for p in ("S1", "S5")} == {2}
    first, solo = (pd.read_csv(tmp_path / s / "pilot-group" / "S1" / "trials.csv") for s in ("t", "a"))
    assert len(first) == len(solo) and first.iloc[0].equals(solo.iloc[0])
    agent = make_partner(f"learned:{tmp_path / 't' / 'pilot-group' / 'S5' / 'agent-tilt_x.pt'}", seat="tilt_x")
    assert agent.act(np.zeros(8, np.float32)).shape == (1,)
