"""``coplay fit-sim``: known physics recovered from a simulated lab, a loadable config, and bad input refused.

The simulated lab is a MuJoCo maze with a changed drive and ball (``TRUTH``), seen as a lab's mocap sees it: every
state 20 to 40 ms old when the frame's commands go out (that age recorded as the frame's latency, as a real-time
tray records it), its rates through the lab estimator's low-pass filter, and noise on everything. Its manifest
carries the default MazeConfig, as a lab session's does, so the fit starts from the defaults.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import shutil
import tomllib
from collections import deque

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from coplay.analysis.fit_sim import FitError, fit_sim, inertia_factor, load_config, trials_of
from coplay.cli import main
from coplay.core.config import MazeConfig, TrayLimits, config_from_dict
from coplay.env import MazeEnv
from coplay.physics.mujoco_tray import MujocoTray
from coplay.physics.tray import FrameResult
from coplay.play import run_trials
from coplay.play.recording import Recorder, load
from partners import make_partner

PRIOR = MazeConfig()  # what the lab's manifest says
TRUTH = PRIOR.replace(
    limits={"response_time": 0.08},
    actuation_delay=0.06,
    friction=(0.3, PRIOR.friction[1], 1.0e-3),
    shell_thickness=0.005,  # inertia factor 0.568, against the default ball's 0.624
)
LATENCY_STEPS = (2, 3, 4)  # physics steps (10 ms) a frame's observed state is old: 30 ms on average
RATE_FILTER = 0.05  # s, as coplay.clock.timing.LabTiming.filter_time
# Mocap noise: ball position (m), ball velocity (m/s), tray angle (rad), tray rate (rad/s).
NOISE = np.array([5e-4, 5e-4, 0.02, 0.02, 3e-4, 3e-4, 5e-3, 5e-3])


class SimulatedLab:
    """A ``Tray``: ``MujocoTray`` with the true physics, reporting each state as a lab's mocap and estimator do."""

    def __init__(self, truth: MazeConfig, prior: MazeConfig, seed: int) -> None:
        self.inner = MujocoTray(truth)
        self.inner.trace_every = 1  # every physics step's state, to take the one the mocap saw
        self.config = prior
        self.rng = np.random.default_rng(seed)
        self.past: deque[np.ndarray] = deque(maxlen=max(LATENCY_STEPS) + 1)
        self.filtered = np.zeros(8)
        self.alpha = truth.timestep / (RATE_FILTER + truth.timestep)

    def _step(self, state: np.ndarray) -> None:
        # The estimator's velocities lag the true ones by its low-pass filter.
        self.filtered[2:4] += self.alpha * (state[2:4] - self.filtered[2:4])
        self.filtered[6:8] += self.alpha * (state[6:8] - self.filtered[6:8])
        seen = state.copy()
        seen[[2, 3, 6, 7]] = self.filtered[[2, 3, 6, 7]]
        self.past.append(seen)

    def _seen(self, steps: int) -> np.ndarray:
        return self.past[-1 - steps] + NOISE * self.rng.standard_normal(8)

    def check_state(self, state: np.ndarray) -> None:
        self.inner.check_state(state)

    def reset(self, state: np.ndarray) -> np.ndarray:
        s = self.inner.reset(state)
        self.filtered = s.copy()
        self.past.clear()
        self.past.extend([s.copy()] * (max(LATENCY_STEPS) + 1))
        self.age = 0
        return self._seen(0)

    def apply(self, theta_rate: float, phi_rate: float) -> FrameResult:
        # As RealTray: a frame's timing is the age of the state its commands acted on, the one the frame before
        # returned; the state this frame returns (the next observation) is as old as the next frame will say.
        timing = (self.age * self.inner.config.timestep + self.rng.normal(0.0, 2e-4), 0.0)  # a clock is not exact
        result = self.inner.apply(theta_rate, phi_rate)
        for _, state in self.inner.trace:
            self._step(np.asarray(state))
        self.age = int(self.rng.choice(LATENCY_STEPS))
        return result._replace(state=self._seen(self.age), timing=timing)

    def state(self) -> np.ndarray:
        return self._seen(0)

    def end_trial(self) -> None:
        pass

    def scene(self):
        return self.inner.scene()

    def close(self) -> None:
        pass


def record(folder, truth: MazeConfig, trials: int, frames: int, seed: int = 0, lab: bool = True):
    """A recorded session: on the simulated lab, or (``lab=False``) on the plain simulation of ``truth``."""
    config = PRIOR.replace(max_frames=frames) if lab else truth.replace(max_frames=frames)
    env = MazeEnv(backend=SimulatedLab(truth.replace(max_frames=frames), config, seed)) if lab else MazeEnv(config)
    # A noisy scripted strategy in one seat and a novice in the other: the tray swings and the ball rolls, hits
    # walls and slides along them, which is what each parameter shows in.
    partners = {"tilt_x": make_partner("waypoint:noise=0.5", config, seat="tilt_x"),
                "tilt_y": make_partner("scripted:novice", config, seat="tilt_y")}  # fmt: skip
    run_trials(env, partners, trials, recorder=Recorder(folder, config=env.config, partners=partners), seed=seed)
    return folder


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """One fit of the simulated lab through the command line: its report, its config file and its output."""
    root = tmp_path_factory.mktemp("fit-sim")
    session = record(root / "lab", TRUTH, trials=5, frames=150)
    out, report = root / "maze.toml", root / "report"
    argv = ["fit-sim", str(session), "-o", str(out), "--report", str(report), "--latency", "measured",
            "--rate-filter", str(RATE_FILTER), "--quiet"]  # fmt: skip
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = main(argv)
    return code, json.loads((report / "fit.json").read_text()), out, report, printed.getvalue(), session


def test_fit_sim_recovers_the_drive_the_latency_and_the_ball_of_a_simulated_lab(fitted):
    code, report, *_ = fitted
    assert code == 0
    drive, ball = report["drive"], report["ball"]
    truth = {
        "response_time": (drive["response_time"], TRUTH.limits.response_time, 0.10),
        "actuation_delay": (drive["delay"], TRUTH.actuation_delay, 0.10),
        "latency": (drive["latency"], 0.01 * np.mean(LATENCY_STEPS), 0.10),
        "sliding_friction": (ball["sliding"], TRUTH.friction[0], 0.10),
        "rolling_friction": (ball["rolling"], TRUTH.friction[2], 0.10),
        "inertia_factor": (ball["inertia"], inertia_factor(TRUTH), 0.05),
    }
    for name, (estimate, true, tolerance) in truth.items():
        assert estimate["name"] == name
        assert abs(estimate["value"] / true - 1) < tolerance, f"{name}: {estimate['value']:.4g}, truth {true:.4g}"
        assert estimate["low"] < estimate["value"] < estimate["high"], f"{name} has an interval around it"
        assert not estimate["at_bound"]
    # Each started from the recorded (default) config, well away from the truth.
    assert abs(ball["sliding"]["prior"] / TRUTH.friction[0] - 1) > 0.3
    assert abs(ball["inertia"]["prior"] / inertia_factor(TRUTH) - 1) > 0.08
    assert ball["rms"] < ball["prior_rms"], "the fitted ball predicts the recorded paths better than the default"


def test_the_report_gives_every_trials_residual_and_the_fit_is_printed(fitted):
    code, report, _, folder, printed, session = fitted
    trials = report["trials"]
    assert [t["trial"] for t in trials] == [t.index for t in load(session).trials]
    for t in trials:
        assert t["recording"] == str(session) and t["frames"] > 0
        assert 0 < t["angle_rms"] < 5e-3 and 0 < t["rate_rms"] < 0.05 and 0 < t["ball_rms"] < 0.01
    lines = (folder / "trials.csv").read_text().splitlines()
    assert lines[0].split(",")[:3] == ["recording", "trial", "frames"] and len(lines) == len(trials) + 1
    for name in (
        "response_time",
        "actuation_delay",
        "latency",
        "sliding_friction",
        "rolling_friction",
        "inertia_factor",
    ):
        assert name in printed
    assert (folder / "fit.txt").read_text().strip() in printed


def test_the_written_config_loads_and_holds_the_fitted_physics(fitted):
    _, report, out, *_ = fitted
    loaded = load_config(out)
    assert loaded == config_from_dict(tomllib.loads(out.read_text()))
    assert loaded == config_from_dict(report["config"])
    drive, ball = report["drive"], report["ball"]
    assert loaded.limits.response_time == pytest.approx(drive["response_time"]["value"])
    # The simulation's seats see the state at once: its delay is the whole loop's, drive and mocap, in whole steps.
    loop = drive["delay"]["value"] + drive["latency"]["value"]
    assert loaded.actuation_delay == pytest.approx(round(loop / PRIOR.timestep) * PRIOR.timestep)
    assert loaded.actuation_delay == pytest.approx(TRUTH.actuation_delay + 0.03)
    assert loaded.friction == pytest.approx((ball["sliding"]["value"], PRIOR.friction[1], ball["rolling"]["value"]))
    assert inertia_factor(loaded) == pytest.approx(ball["inertia"]["value"], rel=1e-6)
    # Everything the fit does not touch is the recording's.
    assert loaded.replace(limits=PRIOR.limits, actuation_delay=0.0, friction=PRIOR.friction,
                          shell_thickness=PRIOR.shell_thickness) == PRIOR.replace(max_frames=150)  # fmt: skip
    MazeEnv(loaded).reset(seed=0)  # and the simulation runs on it


def test_a_simulated_recording_is_fitted_from_its_actions_with_no_latency(tmp_path):
    """A plain simulated recording (no mocap): the actions through the simulation's governor, the states current;
    the drive-only fit finds the drive exactly."""
    truth = PRIOR.replace(limits={"response_time": 0.12}, actuation_delay=0.3)
    recording = load(record(tmp_path / "sim", truth, trials=2, frames=60, lab=False))
    (trial, *_) = trials_of(recording)
    assert trial.governed and not trial.measured and np.all(trial.ages == 0)
    result = fit_sim([recording], ball=False)
    assert result.ball is None and result.drive.rate_filter == 0.0
    assert result.drive.response_time.value == pytest.approx(0.12, rel=1e-3)
    assert result.drive.delay.value == pytest.approx(0.3, abs=1e-3)
    assert result.drive.angle_rms < 1e-5, "the replayed drive is MujocoTray's, exactly"
    assert result.config.actuation_delay == pytest.approx(0.3)
    assert any("no measured latency" in note for note in result.notes)


# -- bad input -------------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    return record(tmp_path_factory.mktemp("small") / "sim", PRIOR, trials=2, frames=12, lab=False)


def _rewrite_trial(folder, change) -> None:
    """Rewrite trial 0's file with ``change(table)``, keeping its metadata."""
    path = folder / "trial_00000.parquet"
    table = pq.read_table(path)
    pq.write_table(change(table).replace_schema_metadata(table.schema.metadata), path)


def _copy(src, dst):
    shutil.copytree(src, dst)
    return dst


def _fit(argv, capsys):
    code = main(["fit-sim", *argv, "--quiet"])
    return code, capsys.readouterr().err


def test_a_trial_without_a_needed_column_is_named(small, tmp_path, capsys):
    folder = _copy(small, tmp_path / "no-theta")
    _rewrite_trial(folder, lambda t: t.drop_columns(["theta"]))
    code, err = _fit([str(folder), "-o", str(tmp_path / "m.toml")], capsys)
    assert code == 2 and "trial_00000.parquet" in err and "'theta'" in err
    assert not (tmp_path / "m.toml").exists()


def test_a_trial_with_missing_values_names_the_trial_and_the_columns(small, tmp_path, capsys):
    folder = _copy(small, tmp_path / "nan-phi")

    def blank(table: pa.Table) -> pa.Table:
        phi = table.column("phi").to_numpy().copy()
        phi[3] = np.nan
        return table.set_column(table.schema.get_field_index("phi"), "phi", pa.array(phi, type=pa.float32()))

    _rewrite_trial(folder, blank)
    code, err = _fit([str(folder), "-o", str(tmp_path / "m.toml")], capsys)
    assert code == 2 and f"{folder} trial 0" in err and "['phi']" in err and "not finite" in err
    with pytest.raises(FitError, match=r"\['phi'\]"):
        fit_sim([load(folder)])


def test_a_measured_latency_needs_the_frames_timing(small, tmp_path, capsys):
    code, err = _fit([str(small), "-o", str(tmp_path / "m.toml"), "--latency", "measured"], capsys)
    assert code == 2 and f"{small} trial 0" in err and "frame timing" in err and "latency_ms" in err


def test_too_few_frames_is_nothing_to_fit(tmp_path, capsys):
    short = record(tmp_path / "short", PRIOR, trials=1, frames=2, lab=False)
    code, err = _fit([str(short), "-o", str(tmp_path / "m.toml")], capsys)
    assert code == 2 and "nothing to fit" in err and str(short) in err


def test_missing_recordings_and_bad_arguments_are_refused(small, tmp_path, capsys):
    code, err = _fit([str(tmp_path / "nowhere"), "-o", str(tmp_path / "m.toml")], capsys)
    assert code == 2 and "nowhere" in err and "manifest.json" in err
    code, err = _fit([str(small), "-o", str(tmp_path)], capsys)
    assert code == 2 and "-o" in err and "a folder, not a file" in err
    for option, value in (("--latency", "soon"), ("--latency", "-0.1"), ("--rate-filter", "nan")):
        with pytest.raises(SystemExit) as refused:
            main(["fit-sim", str(small), "-o", str(tmp_path / "m.toml"), option, value])
        assert refused.value.code == 2 and f"argument {option}" in capsys.readouterr().err


def test_recordings_of_different_mazes_are_not_fitted_together(small, tmp_path):
    other = record(tmp_path / "other", PRIOR.replace(ball="solid"), trials=1, frames=12, lab=False)
    with pytest.raises(FitError, match="another ball"):
        fit_sim([load(small), load(other)])


def test_a_config_file_that_is_not_a_maze_is_refused(tmp_path):
    (tmp_path / "bad.toml").write_text("tray_size = 0.5\ncolour = 'red'\n")
    with pytest.raises(FitError, match=r"unknown MazeConfig field\(s\) \['colour'\]"):
        load_config(tmp_path / "bad.toml")
    (tmp_path / "broken.toml").write_text("tray_size = \n")
    with pytest.raises(FitError, match="not valid TOML"):
        load_config(tmp_path / "broken.toml")
    assert math.isinf(load_config(_written(tmp_path, PRIOR.replace(capture_speed=math.inf))).capture_speed)


def _written(folder, config: MazeConfig):
    from coplay.analysis.fit_sim import config_toml

    path = folder / "maze.toml"
    path.write_text(config_toml(config, ["a comment"]))
    return path


def test_the_config_writer_round_trips_every_kind_of_field(tmp_path):
    config = PRIOR.replace(inner_walls=((0.0, 0.0, 0.1, 0.1),), start_positions=((0.1, 0.1), (-0.1, 0.1)),
                           ball="solid", limits=TrayLimits(max_angle=0.08))  # fmt: skip
    assert load_config(_written(tmp_path, config)) == config
