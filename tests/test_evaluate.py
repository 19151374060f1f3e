"""coplay evaluate: any agent against the held-out suite eval-v1 on maze-paper-v1, with intervals and comparisons."""

import json
import shutil

import mujoco
import numpy as np
import pytest
import torch

from coplay.benchmark.evaluate import PolicyPartner, evaluate, load_agent
from coplay.benchmark.evaluation_output import evaluation_record, load_evaluation
from coplay.benchmark.suite import load_suite
from coplay.cli import main
from coplay.core.errors import ConfigError, FileError
from coplay.tasks import get_task
from partners import WaypointController

SEAT, OTHER = "tilt_x", "tilt_y"
CONFIG = get_task("maze-paper-v1").config


def cheap_members(count=2):
    """The easiest members that fill the other seat and load no network: few trials of them keep the tests fast."""
    members = sorted(load_suite("eval-v1").members(OTHER), key=lambda m: (m.kind == "learned", m.rung, m.name))
    return [m.name for m in members[:count]]


MEMBERS = cheap_members()


def run(capsys, *argv):
    code = main(["evaluate", *argv, "--no-progress"])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def expert(tmp_path_factory):
    """scripted:expert in tilt_x, 4 trials with each of two members: the folder coplay evaluate writes."""
    out = tmp_path_factory.mktemp("eval") / "expert"
    argv = ["evaluate", "scripted:expert", "--seat", SEAT, "--trials", "4", "--members", *MEMBERS]
    assert main([*argv, "--out", str(out), "--no-progress"]) == 0
    return out


def test_an_evaluation_writes_its_record_table_and_figure(expert):
    record = json.loads((expert / "evaluation.json").read_text())
    task, suite = get_task("maze-paper-v1"), load_suite("eval-v1")
    assert record["task"]["id"] == task.id and record["task"]["version"] == task.version
    assert record["suite"]["name"] == suite.name and record["suite"]["version"] == suite.version
    assert record["seat"] == SEAT and record["agent"]["spec"] == "scripted:expert"
    assert record["agent"]["describe"]["kind"] == "scripted"
    assert record["coplay_version"] and record["trials"] == 4
    assert record["versions"]["mujoco"] == mujoco.__version__ and record["versions"]["torch"] == torch.__version__
    assert [p["name"] for p in record["partners"]] == sorted(MEMBERS, key=lambda n: _rung(n))
    for entry in [*record["partners"], record["overall"]]:
        low, high = entry["ci95"]
        assert low <= entry["mean_score"] <= high, entry
        assert min(0, low) <= entry["iqm"] <= 200 and 0 <= entry["success"] <= 1
    for partner in record["partners"]:
        assert partner["n"] == len(partner["scores"]) == 4
        assert partner["mean_score"] == pytest.approx(np.mean(partner["scores"]))
    assert record["overall"]["n"] == 4 * len(MEMBERS)
    assert record["overall"]["mean_score"] == pytest.approx(np.mean([p["mean_score"] for p in record["partners"]]))
    rows = (expert / "evaluation.csv").read_text().splitlines()
    assert rows[0].startswith("partner,kind,rung,success,mean_score,iqm,ci95_low,ci95_high,n")
    assert [r.split(",")[0] for r in rows[1:]] == [*(p["name"] for p in record["partners"]), "overall"]
    assert (expert / "evaluation.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert load_evaluation(expert)["overall"] == record["overall"]


def _rung(name):
    return next(m.rung for m in load_suite("eval-v1").members(OTHER) if m.name == name)


def test_the_table_is_printed_and_the_evaluation_is_reproducible(tmp_path, capsys, expert):
    code, out, _ = run(capsys, "scripted:expert", "--seat", SEAT, "--trials", "4", "--members", *MEMBERS,
                       "--out", str(tmp_path / "again"))  # fmt: skip
    assert code == 0
    assert "mean score [95% CI]" in out and "overall" in out and all(name in out for name in MEMBERS)
    assert (tmp_path / "again" / "evaluation.json").read_text() == (expert / "evaluation.json").read_text()


def test_the_interval_narrows_with_more_trials():
    widths = []
    for trials in (4, 32):
        record = evaluation_record(evaluate("waypoint:noise=0.2", SEAT, trials=trials, members=MEMBERS, progress=False))
        low, high = record["overall"]["ci95"]
        assert low <= record["overall"]["mean_score"] <= high
        widths.append(high - low)
    assert widths[1] < widths[0] / 1.5, widths


def test_a_module_callable_policy_evaluates(tmp_path, capsys):
    out = tmp_path / "policy"
    code, printed, err = run(capsys, "tests.example_policy:steer", "--seat", SEAT, "--trials", "2",
                             "--members", MEMBERS[0], "--out", str(out))  # fmt: skip
    assert code == 0, err
    record = load_evaluation(out)
    assert record["agent"] == {"spec": "tests.example_policy:steer",
                               "describe": {"kind": "policy", "name": "tests.example_policy:steer"}}  # fmt: skip
    assert record["partners"][0]["n"] == 2 and record["overall"]["mean_score"] > 0, "the policy steers"


def test_every_shape_of_module_callable_becomes_a_partner():
    assert isinstance(load_agent("tests.example_policy:steer", SEAT, CONFIG), PolicyPartner)
    assert isinstance(load_agent("tests.example_policy:Policies.hold", SEAT, CONFIG), PolicyPartner)
    assert load_agent("tests/example_policy.py:make_agent", SEAT, CONFIG).config is CONFIG  # a file, a factory
    made = load_agent("tests.example_policy:Agent", SEAT, CONFIG)
    assert made.name == "example-agent" and made.config is CONFIG
    assert isinstance(load_agent("tests.example_policy:ready", SEAT, CONFIG), WaypointController)
    assert load_agent("scripted:expert", SEAT, CONFIG).name == "expert"
    variadic = load_agent("tests.example_policy:variadic", SEAT, CONFIG)  # *args alone, as a torch module
    assert isinstance(variadic, PolicyPartner) and variadic.act(np.zeros(8, np.float32)).shape == (1,)


def test_a_policy_that_returns_nan_or_a_wrong_shape_is_stopped(capsys, tmp_path):
    with pytest.raises(ValueError, match=r"agent tests.example_policy:broken: .*\[nan\]; actions must be finite"):
        evaluate("tests.example_policy:broken", SEAT, trials=1, members=MEMBERS[:1], progress=False)
    code, _, err = run(capsys, "tests.example_policy:two_actions", "--seat", SEAT, "--trials", "1",
                       "--members", MEMBERS[0], "--out", str(tmp_path / "x"))  # fmt: skip
    assert code == 2 and "shape (2,)" in err and f"with {MEMBERS[0]}, trial 0" in err
    assert not (tmp_path / "x" / "evaluation.json").exists()


@pytest.mark.parametrize(
    ("spec", "named"),
    [
        ("nonsense", "kinds: zero, random"),
        ("scripted:nobody", "known: expert"),
        ("no_such_module_here:act", "no module named 'no_such_module_here'"),
        ("tests.example_policy:missing", "has no attribute 'missing'; its callables: Agent"),
        ("tests.example_policy:NOT_CALLABLE", "not callable"),
        ("tests.example_policy:not_a_partner", "returned a int, not a Partner"),
        ("tests.example_policy:needs_three", "takes 3 arguments"),
        ("tests/no_such_file.py:act", "no such Python file"),
    ],
)
def test_a_bad_agent_spec_is_named_with_the_choices(spec, named):
    with pytest.raises(ConfigError) as caught:
        load_agent(spec, SEAT, CONFIG)
    assert named in str(caught.value) and spec in str(caught.value)


def test_unknown_tasks_suites_members_and_seats_name_the_choices(capsys, tmp_path):
    out = ["--out", str(tmp_path / "x")]
    code, _, err = run(capsys, "scripted:expert", "--seat", SEAT, "--task", "maze-nope-v1", *out)
    assert code == 2 and "unknown task 'maze-nope-v1'" in err and "maze-paper-v1" in err
    code, _, err = run(capsys, "scripted:expert", "--seat", SEAT, "--suite", "eval-v0", *out)
    assert code == 2 and "eval-v0" in err and "eval-v1" in err
    code, _, err = run(capsys, "scripted:expert", "--seat", SEAT, "--members", "nobody", *out)
    assert code == 2 and "nobody" in err and MEMBERS[0] in err
    code, _, err = run(capsys, "nonsense", "--seat", SEAT, *out)
    assert code == 2 and "kinds: zero" in err
    with pytest.raises(SystemExit):
        main(["evaluate", "scripted:expert", "--seat", "tilt_z"])
    assert "tilt_x" in capsys.readouterr().err
    assert not (tmp_path / "x").exists(), "nothing is written before every argument is checked"


def test_against_a_baseline_adds_the_probability_of_improvement(expert, tmp_path, capsys):
    out = tmp_path / "zero"
    code, printed, err = run(capsys, "zero", "--seat", SEAT, "--trials", "3", "--members", *MEMBERS,
                             "--against", str(expert / "evaluation.json"), "--out", str(out))  # fmt: skip
    assert code == 0, err
    against = load_evaluation(out)["against"]
    assert against["agent"] == "scripted:expert" and against["file"] == str(expert / "evaluation.json")
    # zero holds its axis still and never scores: it loses every pair to an expert trial that scored and ties
    # (counting one half) those that did not; averaged over partners
    expert_scores = [p["scores"] for p in load_evaluation(expert)["partners"]]
    expected = np.mean([0.5 * np.mean(np.asarray(s) == 0) for s in expert_scores])
    assert against["probability_of_improvement"] == pytest.approx(expected) and expected < 0.25
    low, high = against["ci95"]
    assert 0 <= low <= against["probability_of_improvement"] <= high <= 0.5
    assert set(against["partners"]) == set(MEMBERS)
    assert "P(better than scripted:expert)" in printed
    assert (out / "evaluation.csv").read_text().splitlines()[0].endswith(",poi,poi_low,poi_high")

    itself = tmp_path / "itself"
    argv = ["scripted:expert", "--seat", SEAT, "--trials", "4", "--members", *MEMBERS]
    assert run(capsys, *argv, "--against", str(expert), "--out", str(itself))[0] == 0
    assert load_evaluation(itself)["against"]["probability_of_improvement"] == 0.5


def test_a_baseline_of_another_task_suite_or_seat_is_refused_before_playing(expert, tmp_path, capsys):
    record = json.loads((expert / "evaluation.json").read_text())
    for key, change, named in (("task", {"version": 99}, "task maze-paper-v1 version 99"),
                               ("suite", {"name": "eval-v0"}, "suite eval-v0 version")):  # fmt: skip
        other = tmp_path / f"{key}.json"
        other.write_text(json.dumps({**record, key: {**record[key], **change}}))
        code, _, err = run(capsys, "zero", "--seat", SEAT, "--against", str(other), "--out", str(tmp_path / key))
        assert code == 2 and named in err, err
        assert not (tmp_path / key).exists()
    code, _, err = run(capsys, "zero", "--seat", OTHER, "--against", str(expert), "--out", str(tmp_path / "s"))
    assert code == 2 and f"its agent sat in {SEAT}, this one in {OTHER}" in err
    (tmp_path / "bad.json").write_text("{not json")
    for bad, named in ((tmp_path / "bad.json", "not valid JSON"), (tmp_path / "none.json", "no such evaluation file")):
        code, _, err = run(capsys, "zero", "--seat", SEAT, "--against", str(bad), "--out", str(tmp_path / "b"))
        assert code == 2 and named in err
    (tmp_path / "foreign.json").write_text('{"hello": 1}')
    with pytest.raises(FileError, match="not a coplay evaluation"):
        load_evaluation(tmp_path / "foreign.json")


def test_coplay_report_shows_the_evaluations(expert, tmp_path, capsys):
    folder = tmp_path / "evaluations"
    shutil.copytree(expert, folder / "expert")
    argv = ["zero", "--seat", SEAT, "--trials", "2", "--members", *MEMBERS, "--against", str(expert)]
    assert run(capsys, *argv, "--out", str(folder / "zero"))[0] == 0
    assert main(["report", str(folder), "-o", str(tmp_path / "report.html")]) == 0
    page = (tmp_path / "report.html").read_text()
    assert page.count("<h2>Evaluation: ") == 2 and page.count('src="data:image/png;base64,') == 2
    assert "agent scripted:expert in tilt_x" in page and "probability of improvement over scripted:expert" in page
    assert "mean_score" in page and "ci95_low" in page
