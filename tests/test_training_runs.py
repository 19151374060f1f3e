"""Training runs end to end: coplay train, resume, checkpoints, learned partners, both seats, co-learning."""

import json
import tomllib

import numpy as np
import pytest
import torch

from coplay.cli import main
from coplay.core.config import MazeConfig
from coplay.env import MazeEnv
from partners import make_partner
from partners.learned import LearnedPartner
from trainers.checkpoint import CheckpointError, load_checkpoint, load_trainer, save_checkpoint
from trainers.config import SACConfig
from trainers.protocol import parse_protocol, protocol_text
from trainers.runner import ProtocolRun
from trainers.sac import SACTrainer

# Played on a maze whose trials end after SHORT_TRIAL frames: each train step is two trials (an update per frame),
# each test step two trials.
TINY = """
name = "tiny"
repeat = 2
[[steps]]
kind = "train"
frames = 20
updates_per_frame = 1
[[steps]]
kind = "offline"
updates = 10
[[steps]]
kind = "test"
trials = 2
"""
SHORT_TRIAL = 15

# For coplay train, which plays the paper's maze (trials of up to 200 frames): a few updates per trial, not per frame.
CLI_TINY = """
name = "tiny"
repeat = 2
[[steps]]
kind = "train"
trials = 1
updates_per_trial = 20
[[steps]]
kind = "offline"
updates = 20
[[steps]]
kind = "test"
trials = 1
"""


def tiny_run(out, seed=3, seats=("tilt_x",), partner="scripted:intermediate", compile=False):
    torch.manual_seed(seed)
    env = MazeEnv(MazeConfig(max_frames=SHORT_TRIAL))
    protocol = parse_protocol(tomllib.loads(TINY), "tiny.toml", TINY)
    players, specs = {}, {}
    for seat in ("tilt_x", "tilt_y"):
        if seat in seats:
            players[seat] = SACTrainer(SACConfig(compile=compile), seat=seat, maze=env.config)
        else:
            specs[seat] = partner
            players[seat] = make_partner(partner, env.config, seat=seat)
    return ProtocolRun(protocol, players, env=env, seed=seed, out=out, partner_specs=specs, progress=False)


class Interrupted(Exception):
    pass


@pytest.mark.slow
@pytest.mark.parametrize("compile", [False, True], ids=["eager", "compiled"])
def test_resume_gives_the_uninterrupted_run(tmp_path, compile):
    whole = tiny_run(tmp_path / "whole", compile=compile)
    history = whole.run()

    broken = tiny_run(tmp_path / "broken", compile=compile)
    train = broken._train

    def crash_in_second_train(step, index):
        if index == 3:
            train(step, index)  # half the step's trials are played, then the process dies
            raise Interrupted
        train(step, index)

    broken._train = crash_in_second_train
    with pytest.raises(Interrupted):
        broken.run()
    assert broken.position == 3, "checkpointed after the first three steps"
    resumed = ProtocolRun.resume(tmp_path / "broken", progress=False)
    assert resumed.position == 3 and len(resumed.history) < len(history)
    assert resumed.learners["tilt_x"].config.compile == compile
    assert resumed.run() == history
    a = load_checkpoint(tmp_path / "whole" / "agent-tilt_x.pt")["actor"]
    b = load_checkpoint(tmp_path / "broken" / "agent-tilt_x.pt")["actor"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert [r["kind"] for r in history].count("test") == 4
    with pytest.raises(FileExistsError, match="resume it"):
        tiny_run(tmp_path / "whole").run()


def test_checkpoints_load_as_partners_and_refuse_bad_files(tmp_path):
    torch.manual_seed(0)
    trainer = SACTrainer(seat="tilt_y")
    path = save_checkpoint(tmp_path / "agent.pt", trainer)
    trainer.training = False
    learned = LearnedPartner(path)
    obs = np.array([0.1, -0.2, 0.3, 0.0, 0.05, -0.02, 0.4, 0.0], np.float32)
    np.testing.assert_allclose(learned.act(obs), trainer.act(obs), rtol=1e-6)
    assert learned.describe()["sha256"] and learned.seat == "tilt_y"
    restored, _ = load_trainer(path)
    restored.training = False
    np.testing.assert_allclose(restored.act(obs), trainer.act(obs), rtol=1e-6)
    with pytest.raises(ValueError, match="agent for tilt_y; it cannot fill tilt_x"):
        make_partner(f"learned:{path}", seat="tilt_x")

    data = torch.load(path, weights_only=True)
    data["version"] = 99
    torch.save(data, tmp_path / "future.pt")
    with pytest.raises(CheckpointError, match="future.pt: checkpoint format version 99"):
        LearnedPartner(tmp_path / "future.pt")
    (tmp_path / "cut.pt").write_bytes(path.read_bytes()[:500])
    with pytest.raises(CheckpointError, match="cut.pt: not a readable checkpoint"):
        LearnedPartner(tmp_path / "cut.pt")
    torch.save({"weights": torch.zeros(3)}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="not a coplay SAC checkpoint"):
        load_trainer(tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        LearnedPartner(tmp_path / "absent.pt")
    save_checkpoint(tmp_path / "policy.pt", trainer, full=False)
    assert LearnedPartner(tmp_path / "policy.pt").seat == "tilt_y"
    with pytest.raises(CheckpointError, match="policy-only"):
        load_trainer(tmp_path / "policy.pt")


def test_coplay_train_writes_a_run_that_plays_and_resumes(tmp_path, capsys):
    proto = tmp_path / "tiny.toml"
    proto.write_text(CLI_TINY)
    out = tmp_path / "run"
    argv = ["train", "--protocol", str(proto), "--partner", "scripted:novice", "--out", str(out), "--no-progress"]
    argv += ["--eager"]  # the compiled update is tested in test_fast_update.py
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert text.count("test after") == 2 and "success" in text
    for name in ("run.pt", "agent-tilt_x.pt", "trials.csv", "learning_curve.png"):
        assert (out / name).stat().st_size > 0, name
    assert list((out / "logs").rglob("events.out.tfevents*")), "TensorBoard events"
    assert list((out / "logs").rglob("*.csv")), "TorchRL CSV logs"
    import pandas as pd

    trials = pd.read_csv(out / "trials.csv")
    assert set(trials["kind"]) == {"train", "test"} and (trials["frames"] > 0).all()
    assert main(["play", "--tilt-x", f"learned:{out / 'agent-tilt_x.pt'}", "--trials", "1", "--no-render"]) == 0
    assert main(["train", "--resume", str(out), "--no-progress"]) == 0, "a finished run resumes to its end"
    assert main(argv) == 2 and "resume it" in capsys.readouterr().err
    assert main(["train", "--resume", str(out), "--partner", "zero"]) == 2
    assert main(["train", "--protocol", "co-learning", "--out", str(tmp_path / "c")]) == 2
    assert "give --from CHECKPOINT" in capsys.readouterr().err
    assert main(["train", "--show-protocol", "pilot"]) == 0
    assert tomllib.loads(capsys.readouterr().out)["name"] == "pilot"


@pytest.mark.slow
def test_coplay_train_learner_picks_the_named_learner_and_says_so(tmp_path, capsys):
    proto = tmp_path / "tiny.toml"
    proto.write_text(CLI_TINY)
    argv = ["train", "--protocol", str(proto), "--partner", "scripted:novice", "--no-progress", "--eager"]
    assert main([*argv, "--learner", "robust", "--out", str(tmp_path / "r")]) == 0
    about = json.loads((tmp_path / "r" / "run.json").read_text())
    assert about["sac"]["tilt_x"]["learner"] == "robust" and about["sac"]["tilt_x"]["version"] == "v2"
    robust = str(tmp_path / "r" / "agent-tilt_x.pt")
    assert main(["play", "--tilt-x", f"learned:{robust}", "--trials", "1", "--no-render"]) == 0, "a 2 x 64 agent plays"
    assert main([*argv, "--out", str(tmp_path / "p")]) == 0
    assert json.loads((tmp_path / "p" / "run.json").read_text())["sac"]["tilt_x"]["learner"] == "paper"
    capsys.readouterr()
    agent = str(tmp_path / "p" / "agent-tilt_x.pt")
    assert main([*argv, "--from", agent, "--learner", "robust", "--out", str(tmp_path / "x")]) == 2
    assert "continues an agent as the learner it is: drop --learner" in capsys.readouterr().err
    assert main(["train", "--resume", str(tmp_path / "p"), "--learner", "robust"]) == 2


def test_both_seats_learn_each_from_its_own_transitions(tmp_path):
    run = tiny_run(tmp_path / "both", seats=("tilt_x", "tilt_y"))
    history = run.run()
    x, y = run.learners["tilt_x"], run.learners["tilt_y"]
    trained = sum(r["frames"] for r in history if r["kind"] == "train")
    assert len(x.learner) == len(y.learner) == trained
    assert not torch.equal(x.learner.buffer[:5]["action"], y.learner.buffer[:5]["action"])
    assert LearnedPartner(tmp_path / "both" / "agent-tilt_y.pt").seat == "tilt_y"


def test_co_learning_starts_from_a_pretrained_agent(tmp_path, capsys):
    text = protocol_text("pretrain")[0].replace("trials = 8", "trials = 2").replace("updates = 30000", "updates = 50")
    (tmp_path / "pre.toml").write_text(text.replace("trials = 10", "trials = 1"))
    co = protocol_text("co-learning")[0].replace("repeat = 8", "repeat = 2").replace("trials = 10", "trials = 2")
    co = co.replace("buffer_size = 1000", "buffer_size = 300")  # fewer frames than the trials play
    (tmp_path / "co.toml").write_text(co.replace("updates_per_trial = 200", "updates_per_trial = 7"))
    pretrain = ["train", "--protocol", str(tmp_path / "pre.toml"), "--out", str(tmp_path / "pre"), "--no-progress"]
    pretrain += ["--eager"]
    assert main(pretrain) == 0
    pre, _ = load_trainer(tmp_path / "pre" / "agent-tilt_x.pt")
    assert pre.trials_seen == 2 and pre.learner.updates == 50
    argv = ["train", "--protocol", str(tmp_path / "co.toml"), "--from", str(tmp_path / "pre" / "agent-tilt_x.pt")]
    argv += ["--partner", "scripted:P3", "--out", str(tmp_path / "co"), "--no-progress", "--eager"]
    assert main(argv) == 0
    assert "success per 10-trial block" in capsys.readouterr().out
    co_agent, _ = load_trainer(tmp_path / "co" / "agent-tilt_x.pt")
    assert co_agent.trials_seen == 2 + 4 and co_agent.learner.updates == 50 + 4 * 7
    assert co_agent.frames_seen > 300, "more frames than the buffer holds"
    assert co_agent.config.buffer_size == 300 and len(co_agent.learner) == 300


def test_curves_are_drawn_from_trial_histories(tmp_path):
    from PIL import Image

    from trainers.curves import block_success, curve_points, plot_learning_curve, plot_runs

    def row(kind, step, score, frames):
        won = score > 0
        return {"kind": kind, "step": step, "score": score, "success": won, "agent_frames": frames, "agent": "learner"}

    history = [row("train", 0, s, 100) for s in (0, 0, 50, 0, 0, 0, 0, 0, 0, 0, 120)]
    history += [row("test", 1, s, 1000) for s in (0, 100)] + [row("test", 3, s, 2000) for s in (150, 160)]
    points = curve_points(history)
    assert [(p["frames"], p["mean_score"], p["success_rate"]) for p in points] == [(1000, 50, 0.5), (2000, 155, 1.0)]
    assert points[0]["score_sem"] == pytest.approx(50.0)
    assert block_success(history) == [0.1, 1.0]
    assert Image.open(plot_learning_curve(history, tmp_path / "one.png")).size[0] > 600
    assert Image.open(plot_runs({"a": history, "b": history[:12]}, tmp_path / "many.png")).size[0] > 600
    assert plot_runs({"no tests": history[:11]}, tmp_path / "none.png") is None and not (tmp_path / "none.png").exists()


def test_a_test_step_can_put_another_player_in_the_agents_seat(tmp_path):
    text = (
        'name = "swap"\n[[steps]]\nkind = "train"\ntrials = 1\nupdates_per_trial = 5\n'
        '[[steps]]\nkind = "test"\ntrials = 2\n[[steps]]\nkind = "test"\ntrials = 2\nagent = "scripted:expert"\n'
    )
    protocol = parse_protocol(tomllib.loads(text), "swap.toml", text)
    torch.manual_seed(0)
    env = MazeEnv()
    learner = SACTrainer(seat="tilt_y", maze=env.config)
    players = {"tilt_x": make_partner("scripted:intermediate", env.config, seat="tilt_x"), "tilt_y": learner}
    history = ProtocolRun(protocol, players, env=env, seed=1, progress=False).run()
    swapped = [r for r in history if r["agent"] == "scripted:expert"]
    assert len(swapped) == 2 and all(r["kind"] == "test" for r in swapped)
    assert [r["agent"] for r in history if r["kind"] == "test"] == ["learner"] * 2 + ["scripted:expert"] * 2
    assert sum(r["success"] for r in swapped) == 2, "two scripted players together reach the goal"
    assert learner.trials_seen == 1 and len(learner.learner) == history[0]["frames"], "tests store nothing"
    with pytest.raises(ValueError, match="it needs one learner"):
        both = {s: SACTrainer(seat=s) for s in ("tilt_x", "tilt_y")}
        ProtocolRun(protocol, both, env=env, progress=False)


def test_a_run_whose_run_json_was_not_written_after_its_last_step_finishes_on_resume(tmp_path):
    """A worker killed between run.pt of the last step and run.json: the resumed run counts as finished."""
    import json

    from trainers.launch import finished, train

    out = tmp_path / "run"
    tiny_run(out).run()
    about = json.loads((out / "run.json").read_text())
    (out / "run.json").write_text(json.dumps({**about, "steps_done": about["steps"] - 1}))  # the stale one
    assert not finished(out)
    protocol = parse_protocol(tomllib.loads(TINY), "tiny.toml", TINY)
    assert train(protocol, out, compile=False, progress=False) == "resumed"
    assert finished(out), "run.json now says every step is done"
    assert train(protocol, out, compile=False, progress=False) == "done"
