"""The quick start's main job: `coplay play`."""

import json
import os
import subprocess
import sys

import pytest
from PIL import Image

from coplay.cli import main


def test_play_prints_scores_and_saves_the_first_trial(tmp_path, capsys):
    assert main(["play", "--trials", "3", "--out", str(tmp_path), "--size", "64"]) == 0
    out = capsys.readouterr().out
    rows = [line.split() for line in out.splitlines() if line.split()[-1:] in (["goal"], ["timeout"])]
    assert [int(r[0]) for r in rows] == [0, 1, 2]
    assert [int(r[1]) for r in rows] == [0, 1, 2], "starts alternate over the corners"
    for _, _, frames, score, result in rows:
        assert int(score) == (200 - int(frames) if result == "goal" else 0)
    assert "3 trials: success" in out and "mean score" in out and "(SEM)" in out
    gif = Image.open(tmp_path / "trial_000.gif")
    assert gif.n_frames == int(rows[0][2]) + 1, "one picture per frame, plus the start"
    strip = Image.open(tmp_path / "trial_000_strip.png")
    assert strip.size[1] == 64 and strip.size[0] % 64 == 0


def test_play_rejects_an_unknown_partner(capsys):
    assert main(["play", "--tilt-x", "wizard", "--no-render"]) == 2
    assert "unknown partner kind 'wizard'" in capsys.readouterr().err


def test_console_script_runs():
    done = subprocess.run(
        [sys.executable, "-m", "coplay.cli", "play", "--trials", "1", "--no-render", "--tilt-y", "zero"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert "timeout" in done.stdout, "one seat alone does not reach the goal from corner 0"


def test_record_clone_and_replay_from_the_command_line(tmp_path, capsys):
    rec, proxy = tmp_path / "session", tmp_path / "proxy.pt"
    assert (
        main(
            [
                "play",
                "--trials",
                "4",
                "--no-render",
                "--tilt-y",
                "scripted:S3",
                "--record",
                str(rec),
                "--participant",
                "S3",
            ]
        )
        == 0
    )
    assert "recorded 4 trials" in capsys.readouterr().out
    assert main(["fit-proxy", str(rec), "--seat", "tilt_y", "-o", str(proxy), "--epochs", "5"]) == 0
    assert "cloned tilt_y from 4 trials" in capsys.readouterr().out
    for spec in (f"proxy:{proxy}", f"replay:{rec}", f"replay:{rec}:open-loop"):
        assert main(["play", "--trials", "2", "--no-render", "--tilt-y", spec]) == 0
        assert "2 trials: success" in capsys.readouterr().out
    # Recording into a session that exists needs --append.
    assert main(["play", "--trials", "1", "--no-render", "--record", str(rec)]) == 2
    assert "already holds a recording" in capsys.readouterr().err
    again = ["play", "--trials", "1", "--no-render", "--record", str(rec), "--append", "--tilt-y", "scripted:S3"]
    assert main(again) == 2, "the same seed would record trial 0 of seed 0 a second time"
    assert "resume with another seed" in capsys.readouterr().err
    assert main([*again, "--seed", "1"]) == 0
    assert main(["play", "--trials", "1", "--no-render", "--tilt-y", f"replay:{tmp_path / 'nowhere'}"]) == 2
    assert "no manifest.json" in capsys.readouterr().err


def test_the_parser_is_built_without_torch_pandas_or_the_partners():
    """`coplay --help` stays quick: each subcommand imports what it needs when it runs."""
    code = (
        "import json, sys\nfrom coplay.cli import build_parser\nbuild_parser()\n"
        "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    loaded = set(json.loads(done.stdout.splitlines()[-1]))
    assert loaded.isdisjoint({"torch", "torchrl", "pandas", "pyarrow", "matplotlib", "partners", "trainers"}), loaded


def test_a_bug_keeps_its_traceback_and_only_coplay_s_errors_become_a_line(monkeypatch, capsys):
    from coplay.cli import report
    from coplay.core.errors import ConfigError

    def buggy(args):
        raise ValueError("a bug, not bad input")

    monkeypatch.setattr(report, "run", buggy)
    with pytest.raises(ValueError, match="a bug"):
        main(["report", "anywhere"])

    def refuses(args):
        raise ConfigError("--output: said in one line")

    monkeypatch.setattr(report, "run", refuses)
    assert main(["report", "anywhere"]) == 2
    assert capsys.readouterr().err == "coplay report: --output: said in one line\n"


def test_choices_the_cli_writes_down_are_the_ones_their_modules_take():
    from coplay.cli import train
    from trainers.config import LEARNERS, VERSIONS
    from trainers.launch import SEAT_CHOICES

    assert train.SAC_VERSIONS == VERSIONS and train.SEAT_CHOICES == SEAT_CHOICES
    assert train.LEARNER_CHOICES == tuple(LEARNERS)


TINY = 'name = "tiny"\n[[steps]]\nkind = "train"\ntrials = 1\nupdates_per_trial = 1\n[[steps]]\nkind = "test"\n'
TINY += "trials = 1\n"


def test_coplay_train_prints_no_torchrl_line_per_buffer(tmp_path):
    (tmp_path / "tiny.toml").write_text(TINY)
    argv = ["train", "--protocol", str(tmp_path / "tiny.toml"), "--out", str(tmp_path / "run"), "--eager"]
    env = {k: v for k, v in os.environ.items() if k != "RL_LOGGING_LEVEL"}
    done = subprocess.run([sys.executable, "-m", "coplay.cli", *argv, "--no-progress"], capture_output=True,
                          text=True, timeout=300, env=env)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "Initialized" not in done.stdout + done.stderr, done.stderr
    assert done.stderr.strip() == f"coplay train: tiny -> {tmp_path / 'run'}"
