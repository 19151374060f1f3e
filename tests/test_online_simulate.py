"""An online study played by simulated people: assigned as people are, every trial in the database and in the
recordings alike, and exported by coplay study-data."""

import json
import shutil
from collections import Counter
from pathlib import Path

import pandas as pd
import pytest

from coplay.cli import main
from coplay.core.errors import ConfigError, OutputExistsError
from coplay.online.simulate import simulate
from coplay.online.study_file import Study
from coplay.play.recording import load

DEMO = Path(__file__).resolve().parent.parent / "examples" / "online" / "demo"


@pytest.fixture
def small_study(tmp_path):
    folder = tmp_path / "study"
    shutil.copytree(DEMO, folder)
    path = folder / "study.toml"
    text = path.read_text().replace("participants_per_condition = 6", "participants_per_condition = 2")
    text = text.replace("max_frames = 100", "max_frames = 15").replace("blocks = 2\ntrials_per_block = 3",
                                                                       "blocks = 1\ntrials_per_block = 2")  # fmt: skip
    text = text.replace("after_blocks = [1]\n", "")
    path.write_text(text)
    return path


@pytest.mark.timeout(300)
def test_simulated_people_play_the_study_into_a_database_that_matches_their_recordings(small_study, tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["study-sim", str(small_study), "--out", str(out), "--people", "scripted"]) == 0
    said = json.loads(capsys.readouterr().out)
    assert said["study"] == "demo"
    assert main(["study-data", str(out), "--export", str(tmp_path / "export")]) == 0
    people = pd.read_parquet(tmp_path / "export" / "participants.parquet")
    assert len(people) == 4 and set(people["state"]) == {"completed"}
    assert Counter(people["condition"]) == {"expert": 2, "novice": 2}  # assigned as people would be: balanced
    trials = pd.read_parquet(tmp_path / "export" / "trials.parquet")
    assert Counter(trials["kind"]) == {"practice": 4, "play": 8}
    for row in trials.itertuples():  # each trial row is the trial its recording holds
        recorded = load(out / row.recording).trials[row.recording_trial]
        assert recorded.complete and (recorded.entry["score"], recorded.entry["success"]) == (row.score, row.success)
    for person in people.itertuples():
        played = trials[(trials["participant"] == person.participant) & (trials["kind"] == "play")]
        assert list(played["condition"]) == [person.condition] * 2 and list(played["number"]) == [0, 1]


def test_a_simulation_refuses_a_bad_person_and_a_folder_that_holds_one(small_study, tmp_path):
    study = Study.load(small_study)
    with pytest.raises(ConfigError, match="nobody"):
        simulate(study, tmp_path / "a", people=["scripted:nobody"])
    assert not (tmp_path / "a").exists()
    simulate(study, tmp_path / "b", people=["scripted:P3"], participants=1, progress=lambda line: None)
    with pytest.raises(OutputExistsError, match="already holds a study's data"):
        simulate(study, tmp_path / "b", people=["scripted:P3"], participants=1)
