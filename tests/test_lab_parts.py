"""The lab's small parts: the frame clock, the cues, the lab's timing and the session config."""

import dataclasses
import math
import wave

import pytest

from coplay.cli import main
from coplay.clock.frame_clock import FrameClock
from coplay.clock.timing import DEFAULT_TIMING, LabTiming
from coplay.hardware.cues import Bell, Silent, WavCue, beep_wav, make_cue
from coplay.lab.session import LabSession, SessionConfig, SessionConfigError


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t

    def sleep(self, dt):
        self.t += dt


def test_frames_keep_a_deadline_and_an_overrun_is_counted_and_restarts_it():
    clock = Clock()
    frames = FrameClock(period=0.2, poll_interval=0.01, clock=clock, sleep=clock.sleep)
    assert frames.begin() == 0.0
    clock.t += 0.05  # the frame's work
    assert frames.wait() is False and clock.t == pytest.approx(0.2), "it sleeps to the deadline, not 0.2 s more"
    assert frames.begin() == pytest.approx(0.2)
    clock.t += 0.3  # the work overran the frame
    frames.wait()
    assert frames.overruns == 1 and clock.t == pytest.approx(0.5)
    assert frames.begin() == pytest.approx(0.5), "the next frame starts from now, not from the missed deadline"
    polls = []
    assert frames.wait(lambda: polls.append(clock.t) or len(polls) == 3) is True, "a poll can end the frame"
    assert len(polls) == 3 and clock.t == pytest.approx(0.52)
    # A frame after one that ended early starts now and lasts one period, not up to two from the old deadline:
    # the governor counts on a command being held no longer than that.
    assert frames.begin() == pytest.approx(0.52)
    frames.wait()
    assert clock.t == pytest.approx(0.72)
    stats = frames.stats()
    assert stats["frames"] == 4 and stats["overruns"] == 1


def test_a_frame_begun_exactly_one_period_after_its_deadline_is_a_whole_frame_not_an_empty_one():
    # Begun at deadline + period, the frame would keep the old deadline and last no time at all: tracking unwatched
    # for the frame, and the command due then held to the next deadline without a look.
    clock = Clock()
    frames = FrameClock(period=0.25, poll_interval=0.0625, clock=clock, sleep=clock.sleep)  # exact in binary
    frames.begin()
    frames.wait()  # to its deadline, 0.25
    clock.t = 0.5  # the next command comes at that deadline plus one period
    assert frames.begin() == 0.5 and frames.deadline == 0.75
    polls = []
    assert frames.wait(lambda: polls.append(clock.t) or False) is False
    assert clock.t == 0.75 and polls == [0.5, 0.5625, 0.625, 0.6875, 0.75], "a whole period, watched at every poll"


def test_cues_beep_three_times_before_and_once_after():
    rings = []
    bell = Bell(gap=0.0, sleep=lambda dt: None)
    bell._ring = lambda: rings.append(1)
    bell.countdown()
    bell.end()
    assert len(rings) == 4
    with pytest.raises(ValueError, match="no WAV player found"):
        WavCue(player="no-such-player-here")
    with pytest.raises(ValueError, match="cue must be"):
        make_cue("trumpet")


def test_the_beep_is_a_playable_wav(tmp_path):
    with wave.open(str(beep_wav(tmp_path / "b.wav", duration=0.1, rate=8000)), "rb") as w:
        assert (w.getnchannels(), w.getsampwidth(), w.getframerate(), w.getnframes()) == (1, 2, 8000, 800)


def test_the_lab_timing_is_finite_seconds_and_a_positive_watchdog_rate():
    assert DEFAULT_TIMING == LabTiming() and LabTiming(connect_timeout=2).connect_timeout == 2.0
    assert LabTiming().replace(max_age=0.2).max_age == 0.2 and LabTiming(command_time=0.0).command_time == 0.0
    for field in dataclasses.fields(LabTiming):
        for wrong in (-0.1, math.nan, math.inf, True, "1"):
            with pytest.raises(ValueError, match=f"{field.name} must be a finite number of"):
                LabTiming(**{field.name: wrong})
    with pytest.raises(ValueError, match="watchdog_hz must be a finite number of Hz > 0"):
        LabTiming(watchdog_hz=0.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        DEFAULT_TIMING.max_age = 1.0


SESSION = {"participant": "P1", "human_seat": "tilt_y", "protocol": "co-learning", "calibration": "lab.json",
           "robot": {"host": "10.0.0.2"}, "mocap": {"server": "10.0.0.3"}}  # fmt: skip


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"seat": "tilt_x"}, "unknown key\\(s\\) \\['seat'\\]"),
        ({"human_seat": "tilt_z"}, "human_seat must be one of"),
        ({"participant": None}, "participant is required"),
        ({"robot": {"host": "x", "speed": 3}}, "\\[robot\\]: unknown key\\(s\\) \\['speed'\\]"),
        ({"mocap": {}}, "give \\[robot\\] host and \\[mocap\\] server"),
    ],
)
def test_a_bad_session_config_is_refused_naming_what_is_wrong(change, message):
    data = {k: v for k, v in {**SESSION, **change}.items() if v is not None}
    with pytest.raises(SessionConfigError, match=message):
        SessionConfig.parse(data, "session.toml")


def test_a_session_config_resolves_paths_and_seats(tmp_path):
    config = SessionConfig.parse({**SESSION, "agent": "pre/agent-tilt_x.pt"}, "s.toml", base=tmp_path)
    assert config.agent_seat == "tilt_x" and config.calibration == tmp_path / "lab.json"
    assert config.agent == tmp_path / "pre" / "agent-tilt_x.pt" and config.cue == "bell"


def test_coplay_lab_run_names_a_missing_session_and_a_missing_calibration(tmp_path, capsys):
    assert main(["lab", "run", "--session", str(tmp_path / "none.toml")]) == 2
    assert "none.toml: no such session config" in capsys.readouterr().err
    (tmp_path / "s.toml").write_text(
        'participant = "P1"\nhuman_seat = "tilt_y"\nprotocol = "co-learning"\ncalibration = "lab.json"\n'
        '[robot]\nhost = "127.0.0.1"\n[mocap]\nserver = "127.0.0.1"\n[cue]\nkind = "none"\n'
    )
    assert main(["lab", "run", "--session", str(tmp_path / "s.toml"), "--out", str(tmp_path / "out")]) == 2
    assert "lab.json: no such calibration file" in capsys.readouterr().err


def test_a_session_gives_its_timing_keys_to_the_lab_timing_and_refuses_bad_ones(tmp_path):
    data = {**SESSION, "robot": {"host": "10.0.0.2", "connect_timeout": 0.5, "watchdog_hz": 10, "acceleration": 30.0},
            "mocap": {"server": "10.0.0.3", "max_age": 0.2, "assumed_latency": 0.1, "data_port": 1511}}  # fmt: skip
    session = LabSession(SessionConfig.parse(data, "s.toml", base=tmp_path), tmp_path / "out", cue=Silent())
    robot, mocap = dict(data["robot"]), dict(data["mocap"])
    timing = session._timing(robot, mocap)
    assert timing == LabTiming(connect_timeout=0.5, watchdog_hz=10.0, command_gap=0.1, max_age=0.2, assumed_latency=0.1)
    assert robot == {"host": "10.0.0.2", "acceleration": 30.0} and mocap == {"server": "10.0.0.3", "data_port": 1511}
    for section, key, wrong in (("robot", "connect_timeout", -1.0), ("mocap", "max_age", math.nan)):
        bad = {**data, section: {**data[section], key: wrong}}
        session = LabSession(SessionConfig.parse(bad, "s.toml", base=tmp_path), tmp_path / "out", cue=Silent())
        with pytest.raises(SessionConfigError, match=f"s.toml: LabTiming.{key}: {key} must be a finite number"):
            session._timing(dict(bad["robot"]), dict(bad["mocap"]))
