"""The quick start's main job: `coplay play`."""

import subprocess
import sys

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
