"""The recording format: what it holds, that it checks what it reads, and that a crash loses at most one trial."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

import coplay
from coplay.physics.tray import STATE_NAMES
from coplay.play import run_trials
from coplay.play.recording import FORMAT_VERSION, MANIFEST, SCHEMA, Recorder, RecordingError, load
from partners import ScriptedHuman, Zero


def record(path, partners, n, *, seed=2, preset="paper", **kwargs):
    env = coplay.parallel_env(preset=preset)
    recorder = Recorder(path, config=env.config, partners=partners, **kwargs)
    return run_trials(env, partners, n, recorder=recorder, seed=seed), recorder


def test_a_session_round_trips(tmp_path):
    partners = {"tilt_x": ScriptedHuman("expert"), "tilt_y": Zero()}
    results, _ = record(tmp_path / "s", partners, 3, participant="S7", notes="dry run")
    rec = load(tmp_path / "s")
    m = rec.manifest
    assert m["format_version"] == FORMAT_VERSION and m["coplay_version"] == coplay.__version__
    assert m["participant"] == "S7" and m["notes"] == "dry run" and m["started"]
    assert m["seats"]["tilt_x"]["kind"] == "scripted" and m["seats"]["tilt_x"]["params"]["reaction_delay"] == 0.18
    assert m["seats"]["tilt_y"]["kind"] == "zero"
    assert json.loads((tmp_path / "s" / MANIFEST).read_text()) == m, "the manifest is plain JSON"
    assert rec.config == coplay.MazeConfig()
    assert [t.index for t in rec.trials] == [0, 1, 2]
    for trial, result in zip(rec.trials, results, strict=True):
        table = trial.table
        assert table.schema.equals(SCHEMA, check_metadata=False)
        assert table.num_rows == result.frames == trial.entry["frames"]
        assert trial.entry["score"] == result.score and trial.entry["start_corner"] == result.start_corner
        frames = trial.to_pandas()
        assert list(frames["frame"]) == list(range(result.frames))
        assert list(frames.columns[3:11]) == list(STATE_NAMES)
        assert trial.states().shape == (result.frames + 1, 8), "the state after the last frame is kept too"
        assert frames["intent_tilt_x"].notna().all() and frames["intent_tilt_y"].isna().all()
        assert (frames["action_tilt_y"] == 0).all()
        assert frames["wall_time"].is_monotonic_increasing
    last = rec.trials[0].to_pandas().iloc[-1]
    assert last["truncated"] and last["truncation_reason"] == "time_limit" and last["reward"] == -1
    assert rec.frames().shape[0] == sum(r.frames for r in results)
    assert not list((tmp_path / "s").glob("*.tmp")), "no temporary files are left behind"


def test_a_goal_frame_is_recorded_as_terminal(tmp_path):
    record(tmp_path / "g", {"tilt_x": ScriptedHuman("expert"), "tilt_y": ScriptedHuman("expert")}, 2)
    for trial in load(tmp_path / "g").trials:
        frames = trial.to_pandas()
        assert trial.entry["success"]
        assert frames["terminated"].iloc[-1] and not frames["terminated"].iloc[:-1].any()
        assert frames["reward"].iloc[-1] == 10 and frames["truncation_reason"].isna().all()


def test_an_existing_session_is_only_appended_to_on_request(tmp_path):
    partners = {"tilt_x": Zero(), "tilt_y": Zero()}
    record(tmp_path / "a", partners, 1, participant="first")
    with pytest.raises(RecordingError, match="already holds a recording"):
        record(tmp_path / "a", partners, 1)
    with pytest.raises(RecordingError, match="trial 0 of a run with seed 2.*another seed"):
        record(tmp_path / "a", partners, 1, append=True)
    experts = {"tilt_x": ScriptedHuman("expert"), "tilt_y": ScriptedHuman("expert")}
    record(tmp_path / "a", experts, 2, append=True, seed=3, participant="second")
    rec = load(tmp_path / "a")
    assert [t.index for t in rec.trials] == [0, 1, 2]
    assert [t.entry["seats"]["tilt_x"]["kind"] for t in rec.trials] == ["zero", "scripted", "scripted"]
    assert rec.manifest["participant"] == "first"
    assert rec.manifest["resumed"][0]["participant"] == "second"
    assert rec.manifest["resumed"][0]["seats"]["tilt_y"]["name"] == "expert"
    with pytest.raises(RecordingError, match="another MazeConfig"):
        record(tmp_path / "a", partners, 1, append=True, preset="latency", seed=4)


def test_a_trial_cut_short_by_an_error_is_kept_and_marked(tmp_path):
    class Breaks(Zero):
        def act(self, observation):
            self.frames = getattr(self, "frames", 0) + 1
            return np.array([np.nan]) if self.frames == 250 else super().act(observation)

    with pytest.raises(ValueError, match="tilt_y.*finite"):
        record(tmp_path / "e", {"tilt_x": Zero(), "tilt_y": Breaks()}, 3)
    rec = load(tmp_path / "e")
    assert [t.complete for t in rec.trials] == [True, False]
    assert rec.trials[1].table.num_rows == 49 and "ValueError" in rec.trials[1].entry["error"]


def test_a_bad_intent_is_refused_and_the_trial_so_far_kept(tmp_path):
    class OddIntent(ScriptedHuman):
        def step_info(self):
            return {"intent": "left"} if getattr(self, "frames", 0) >= 7 else super().step_info()

        def act(self, observation):
            self.frames = getattr(self, "frames", 0) + 1
            return super().act(observation)

    with pytest.raises(ValueError, match="tilt_y gave an intent that is not a number: 'left'"):
        record(tmp_path / "i", {"tilt_x": Zero(), "tilt_y": OddIntent("expert")}, 1)
    trial = load(tmp_path / "i").trials[0]
    assert not trial.complete and trial.table.num_rows == 6


def test_a_learner_that_fails_does_not_lose_the_frame_it_saw(tmp_path):
    class Fails(Zero):
        def observe(self, transition):
            if transition["info"]["frame"] == 10:
                raise RuntimeError("learner broke")

    env = coplay.parallel_env()
    partners = {"tilt_x": Fails(), "tilt_y": ScriptedHuman("novice")}
    with pytest.raises(RuntimeError, match="learner broke"):
        run_trials(env, partners, 1, recorder=Recorder(tmp_path / "o", config=env.config, partners=partners), seed=1)
    trial = load(tmp_path / "o").trials[0]
    assert trial.table.num_rows == 10 and not trial.complete
    np.testing.assert_array_equal(trial.states()[-1], env.state())


@pytest.fixture
def session(tmp_path):
    record(tmp_path / "r", {"tilt_x": Zero(), "tilt_y": Zero()}, 2)
    return tmp_path / "r"


def test_corrupt_truncated_and_foreign_files_give_a_clear_error(session):
    trial = session / "trial_00001.parquet"
    good = trial.read_bytes()
    trial.write_bytes(good[: len(good) // 2])
    with pytest.raises(RecordingError, match=r"trial_00001.parquet: corrupt or truncated"):
        load(session)
    trial.write_bytes(b"not parquet at all" * 10)
    with pytest.raises(RecordingError, match=r"trial_00001.parquet: corrupt or truncated"):
        load(session)
    pq.write_table(pa.table({"x": [1.0, 2.0]}), trial)
    with pytest.raises(RecordingError, match=r"trial_00001.parquet: a Parquet file, but not a coplay trial"):
        load(session)
    trial.unlink()
    assert [t.index for t in load(session).trials] == [0], "a missing trial file is a lost trial, not a broken session"


def test_damaged_trial_summaries_and_partial_files(session):
    trial = session / "trial_00001.parquet"
    table = pq.read_table(trial)
    summary = json.loads(table.schema.metadata[b"coplay.trial"])
    del summary["score"]
    pq.write_table(
        table.replace_schema_metadata({**table.schema.metadata, b"coplay.trial": json.dumps(summary)}), trial
    )
    with pytest.raises(RecordingError, match=r"trial_00001.parquet: its trial summary lacks \['score'\]"):
        load(session)
    trial.unlink()
    (session / "trial_00001.parquet.tmp").write_bytes(b"half a file")
    with pytest.warns(UserWarning, match="ignoring partly written trial file"):
        rec = load(session)
    assert [t.index for t in rec.trials] == [0] and [p.name for p in rec.partial_files] == ["trial_00001.parquet.tmp"]


def test_bad_manifests_give_a_clear_error(session, tmp_path):
    manifest = session / MANIFEST
    good = json.loads(manifest.read_text())
    manifest.write_text(json.dumps({**good, "config": [1, 2]}))
    with pytest.raises(RecordingError, match="no 'config' table"):
        load(session)
    manifest.write_text("{ half a manifest")
    with pytest.raises(RecordingError, match=r"manifest.json: not valid JSON"):
        load(session)
    manifest.write_text(json.dumps({**good, "format": "somebody-else"}))
    with pytest.raises(RecordingError, match="not a coplay recording manifest"):
        load(session)
    manifest.write_text(json.dumps({**good, "format_version": FORMAT_VERSION + 1}))
    with pytest.raises(
        RecordingError, match=f"format version {FORMAT_VERSION + 1}.*reads versions 1 to {FORMAT_VERSION}"
    ):
        load(session)
    with pytest.raises(RecordingError, match="no manifest.json"):
        load(tmp_path)


def test_the_state_after_the_last_frame_is_the_env_s(tmp_path):
    env = coplay.parallel_env()
    partners = {"tilt_x": ScriptedHuman("expert"), "tilt_y": ScriptedHuman("expert")}
    run_trials(env, partners, 1, recorder=Recorder(tmp_path / "f", config=env.config, partners=partners), seed=4)
    np.testing.assert_array_equal(load(tmp_path / "f").trials[0].states()[-1], env.state())


CHILD = """
import sys, time
import coplay
from coplay.play import iter_trials
from coplay.play.recording import Recorder
from partners import ScriptedHuman

class Slow(ScriptedHuman):
    def act(self, observation):
        time.sleep(0.002)  # a lab-paced session, so the kill lands mid-trial
        return super().act(observation)

env = coplay.parallel_env()
partners = {"tilt_x": Slow("novice"), "tilt_y": Slow("novice")}
recorder = Recorder(sys.argv[1], config=env.config, partners=partners)
for result in iter_trials(env, partners, 1000, recorder=recorder, seed=0):
    print(result.trial, flush=True)
"""


@pytest.mark.timeout(120)
def test_a_killed_session_keeps_every_completed_trial(tmp_path):
    path = tmp_path / "killed"
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE, text=True)
    done = [child.stdout.readline() for _ in range(3)]  # three trials finished
    time.sleep(0.15)  # and the fourth is under way
    os.kill(child.pid, signal.SIGKILL)
    child.wait()
    assert all(line.strip() for line in done)
    rec = load(path)  # checks every trial file it finds
    assert len(rec.trials) >= 3
    assert [t.index for t in rec.trials] == list(range(len(rec.trials)))
    assert all(t.complete and t.table.num_rows == t.entry["frames"] > 0 for t in rec.trials)
    on_disk = sorted(p.name for p in path.iterdir() if p.suffix == ".parquet")
    assert on_disk == [f"trial_{t.index:05d}.parquet" for t in rec.trials], "the trial in progress is absent"


@pytest.mark.timeout(120)
def test_a_durable_session_killed_mid_trial_keeps_that_trial_s_frames_as_cut_short(tmp_path):
    path = tmp_path / "killed"
    child = subprocess.Popen([sys.executable, "-c", CHILD.replace("partners=partners)", "partners=partners, "
                              "durable=True)"), str(path)], stdout=subprocess.PIPE, text=True)  # fmt: skip
    done = [child.stdout.readline() for _ in range(2)]
    time.sleep(0.3)  # the third trial under way
    os.kill(child.pid, signal.SIGKILL)
    child.wait()
    assert all(line.strip() for line in done)
    left = [p.name for p in path.iterdir() if p.suffix == ".journal"]
    assert len(left) == 1, left
    env = coplay.parallel_env()
    partners = {"tilt_x": ScriptedHuman("novice"), "tilt_y": ScriptedHuman("novice")}
    resumed = Recorder(path, config=env.config, partners=partners, append=True, durable=True)
    assert not [p for p in path.iterdir() if p.suffix == ".journal"], "the journal is written and removed"
    rec = load(path)
    *kept, cut = rec.trials
    assert all(t.complete for t in kept) and len(kept) >= 2
    assert not cut.complete and "journal" in cut.entry["error"]
    assert cut.index == int(left[0][6:11]) and resumed.next_index == cut.index + 1
    assert cut.table.num_rows == cut.entry["frames"] > 0
    frames = cut.table.column("frame").to_pylist()
    assert frames == list(range(1, len(frames) + 1)) or frames == list(range(len(frames)))
    # The same seed's trial played again gives the frames the journal kept, cell for cell.
    again = tmp_path / "again"
    run_trials(env, partners, cut.entry["run_trial"] + 1, recorder=Recorder(again, config=env.config,
               partners=partners), seed=0)  # fmt: skip
    replay = load(again).trials[cut.entry["run_trial"]].table.drop_columns(["wall_time", "trial"])
    kept_frames = cut.table.drop_columns(["wall_time", "trial"])
    assert kept_frames.equals(replay.slice(0, kept_frames.num_rows))


def test_a_journal_cut_off_mid_line_keeps_its_whole_lines_and_a_bad_one_is_named(tmp_path):
    env = coplay.parallel_env()
    partners = {"tilt_x": Zero(), "tilt_y": Zero()}
    recorder = Recorder(tmp_path / "r", config=env.config, partners=partners, durable=True)
    run_trials(env, partners, 1, recorder=recorder, seed=1)
    assert not list((tmp_path / "r").glob("*.journal"))  # a trial that ended leaves no journal
    recorder.begin_trial(seed=1, run_trial=1, start_corner=0)
    obs = np.zeros(8, np.float32)
    for frame in range(3):
        recorder.record_frame(frame, obs, {"tilt_x": np.zeros(1), "tilt_y": np.zeros(1)}, {}, {"tilt_x": 0.0,
                              "tilt_y": 0.0}, 0.0, False, False, None, obs)  # fmt: skip
    journal = tmp_path / "r" / "trial_00001.journal"
    journal.write_bytes(journal.read_bytes()[:-7])  # the process died inside the last frame's write
    Recorder(tmp_path / "r", config=env.config, partners=partners, append=True, durable=True)
    cut = load(tmp_path / "r").trials[1]
    assert not cut.complete and cut.entry["frames"] == 2
    (tmp_path / "r" / "trial_00002.journal").write_text('{"index": 2}\nnot json\n')
    with pytest.raises(RecordingError, match="trial_00002.journal: not a trial journal"):
        Recorder(tmp_path / "r", config=env.config, partners=partners, append=True, durable=True)


def test_summaries_are_the_trials_entries_without_their_frames_and_a_damaged_file_is_named(tmp_path):
    from coplay.play.recording import summaries

    env = coplay.parallel_env()
    partners = {"tilt_x": ScriptedHuman("novice"), "tilt_y": ScriptedHuman("expert")}
    run_trials(env, partners, 3, recorder=Recorder(tmp_path / "s", config=env.config, partners=partners), seed=2)
    whole, light = load(tmp_path / "s"), summaries(tmp_path / "s")
    assert [(t.index, t.entry, t.complete) for t in light.trials] == [
        (t.index, t.entry, t.complete) for t in whole.trials
    ]
    assert light.config == whole.config and light.manifest == whole.manifest
    file = tmp_path / "s" / "trial_00001.parquet"
    file.write_bytes(file.read_bytes()[:-20])  # its footer cut off
    with pytest.raises(RecordingError, match="trial_00001.parquet: corrupt or truncated Parquet file"):
        summaries(tmp_path / "s")
