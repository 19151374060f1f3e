"""trainers.run_folder.RunFolder: what it writes reads back as the same run, and a bad file is named."""

import json
import tomllib

import numpy as np
import pandas as pd
import pytest
import torch

import coplay
from coplay.core.errors import FileError, OutputExistsError
from trainers.checkpoint import CheckpointError
from trainers.config import SACConfig
from trainers.protocol import parse_protocol
from trainers.run_folder import RunFolder, RunState
from trainers.sac import SACTrainer

TEXT = """
name = "two"
[[steps]]
kind = "train"
trials = 1
[[steps]]
kind = "test"
trials = 1
"""


def a_state(position=1):
    maze = coplay.MazeConfig(max_frames=10)
    learner = SACTrainer(SACConfig(), seat="tilt_x", maze=maze, name="sac-tilt_x")
    row = {"kind": "train", "step": 0, "trial": 0, "score": 12, "success": False, "frames": 10, "start_corner": 2,
           "agent_frames": 10, "agent_updates": 0, "agent": "learner"}  # fmt: skip
    return RunState(
        protocol=parse_protocol(tomllib.loads(TEXT), "two.toml", TEXT),
        seed=7,
        maze=maze,
        learners={"tilt_x": learner},
        partners={"tilt_y": "adaptive:P4"},
        torch_rng=torch.get_rng_state(),
        partner_states={"tilt_y": {"trials": 1}},
        position=position,
        trials_played=1,
        history=[row],
        diagnostics=[{"seat": "tilt_x", "kind": "train", "step": 0, "trial": 1, "q_mean": 0.5}],
        watches={"tilt_x": {"warnings": [{"kind": "q", "updates": 3, "text": "q runs away"}]}},
    )


def test_a_folder_it_wrote_reads_back_as_the_same_run(tmp_path):
    state = a_state()
    folder = RunFolder(tmp_path / "run")
    assert not folder.holds_run and not folder.finished()
    folder.write(state, names={"tilt_y": "P4"})
    assert folder.holds_run
    back = folder.read()
    assert back.protocol.text == TEXT and back.protocol.name == "two" and back.seed == 7 and back.maze == state.maze
    assert back.partners == state.partners and back.partner_states == state.partner_states
    assert (back.position, back.trials_played, back.step_trials, back.step_frames) == (1, 1, 0, 0)
    assert back.history == state.history and back.diagnostics == state.diagnostics and back.watches == state.watches
    assert torch.equal(back.torch_rng, state.torch_rng)
    (seat,) = back.learners
    actor, saved = back.learners[seat].learner.actor.state_dict(), state.learners[seat].learner.actor.state_dict()
    assert seat == "tilt_x" and all(torch.equal(actor[k], saved[k]) for k in saved)
    assert back.learners[seat].config == state.learners[seat].config
    # The files beside run.pt, each what its readers expect.
    assert pd.read_csv(folder.path / "trials.csv").to_dict("records") == state.history
    assert list(pd.read_csv(folder.path / "learner.csv")["q_mean"]) == [0.5]
    person = json.loads((folder.path / "partner-tilt_y.json").read_text())
    assert person == {"name": "P4", "spec": "adaptive:P4", "learnt": {"trials": 1}}
    about = folder.about()
    assert about["seats"] == {"tilt_x": "learner", "tilt_y": "adaptive:P4"} and about["steps_done"] == 1
    assert about["steps"] == 2 and about["warnings"] == {"tilt_x": state.watches["tilt_x"]["warnings"]}
    assert not folder.finished()
    folder.write(a_state(position=2))
    assert folder.finished(), "every step done"
    assert np.isclose(folder.read().history[0]["score"], 12)


def test_a_folder_that_holds_a_run_is_refused_to_a_new_one(tmp_path):
    RunFolder.new(tmp_path / "run").write(a_state())
    with pytest.raises(OutputExistsError, match="run.pt exists: resume it"):
        RunFolder.new(tmp_path / "run")


def test_a_missing_or_corrupt_file_is_named(tmp_path):
    folder = RunFolder(tmp_path / "run")
    with pytest.raises(CheckpointError, match=r"run\.pt"):
        folder.read()
    with pytest.raises(FileError, match=r"run\.json: no such run summary"):
        folder.about()
    folder.path.mkdir()
    (folder.path / "run.json").write_text('{"protocol": "two", "steps_done"')
    with pytest.raises(FileError, match=r"run\.json: not valid JSON"):
        folder.finished()
    (folder.path / "run.json").write_text('{"protocol": "two"}')
    with pytest.raises(FileError, match=r"run\.json: not a coplay run summary \(it lacks \['protocol_source'"):
        folder.about()
    (folder.path / "run.pt").write_bytes(b"not a torch file")
    with pytest.raises(CheckpointError, match=r"run\.pt"):
        folder.read()
    torch.save({"format": "coplay-run", "version": 1, "seed": 0}, folder.path / "run.pt")
    with pytest.raises(CheckpointError, match=r"run\.pt: the run checkpoint lacks \['protocol_text'"):
        folder.read()
