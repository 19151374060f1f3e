"""The quick start's main job: `coplay play`."""

import subprocess
import sys

from PIL import Image

from coplay.cli import main


def test_play_prints_scores_and_saves_the_first_trial(tmp_path, capsys):
    assert main(["play", "--trials", "3", "--out", str(tmp_path), "--size", "64"]) == 0
    out = capsys.readouterr().out
    rows = [line.split() for line in out.splitlines() if line.split() and line.split()[0].isdigit()]
    assert [int(r[0]) for r in rows] == [0, 1, 2]
    assert [int(r[1]) for r in rows] == [0, 1, 2], "starts alternate over the corners"
    for _, _, frames, score, result in rows:
        assert int(score) == (200 - int(frames) if result == "goal" else 0)
    assert "mean score" in out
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
