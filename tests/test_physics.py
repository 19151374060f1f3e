"""The simulated tray against closed-form physics and the drive's limits."""

import math

import mujoco
import numpy as np
import pytest

import coplay
from coplay.core.config import MazeConfig
from coplay.physics import MujocoTray
from coplay.physics.limits import safe_rate
from coplay.physics.mjcf import ball_inertia
from tests.conftest import rest_state

G = 9.81


def rolling_acceleration(config: MazeConfig, tilt: float) -> float:
    """A ball rolling without slipping down a held tilt, against MuJoCo's rolling resistance.

    m a = m g sin(a) - F;  I a / r^2 = F - mu_r N / r   =>   a = g (sin a - mu_r cos a / r) / (1 + I / (m r^2))
    """
    r, roll = config.ball_radius, config.friction[2]
    k = ball_inertia(config) / (config.ball_mass * r**2)
    return G * (math.sin(tilt) - roll * math.cos(tilt) / r) / (1 + k)


def measured_acceleration(config: MazeConfig, axis: str, tilt: float) -> float:
    """Hold the tray at ``tilt`` about ``axis`` and measure the ball's acceleration over two frames."""
    tray = MujocoTray(config)
    theta, phi = (tilt, 0.0) if axis == "theta" else (0.0, tilt)
    tray.reset(np.array(rest_state(-0.12, 0.12, theta=theta, phi=phi)))
    v = [tray.apply(0.0, 0.0).state for _ in range(3)]
    i = 3 if axis == "theta" else 2  # theta rolls the ball along y, phi along x
    return (v[2][i] - v[0][i]) / (2 * config.frame_duration)


@pytest.mark.parametrize("ball", ["hollow", "solid"])
@pytest.mark.parametrize("axis", ["theta", "phi"])
def test_rolling_acceleration_on_a_held_tilt(ball, axis):
    config = MazeConfig(ball=ball)
    measured = measured_acceleration(config, axis, 0.05)
    expected = rolling_acceleration(config, 0.05)
    # phi > 0 lowers the +x edge (ball rolls to +x); theta > 0 raises +y (ball rolls to -y).
    sign = -1 if axis == "theta" else 1
    assert measured == pytest.approx(sign * expected, rel=0.02)


def test_hollow_ball_rolls_slower_than_solid_by_the_inertia_ratio():
    no_roll = {"friction": (0.5, 5e-4, 0.0)}
    hollow_cfg, solid_cfg = MazeConfig(ball="hollow", **no_roll), MazeConfig(ball="solid", **no_roll)
    hollow = measured_acceleration(hollow_cfg, "phi", 0.08)
    solid = measured_acceleration(solid_cfg, "phi", 0.08)
    # Without rolling resistance: 5/7 g sin(a) for the solid ball, g sin(a) / (1 + k) for the shell.
    assert solid == pytest.approx(5 / 7 * G * math.sin(0.08), rel=0.02)
    expected_ratio = rolling_acceleration(solid_cfg, 0.08) / rolling_acceleration(hollow_cfg, 0.08)
    assert solid / hollow == pytest.approx(expected_ratio, rel=0.02)
    assert 1.10 < solid / hollow < 1.20


def test_ball_masses_match_acrylic():
    assert MazeConfig(ball="solid").ball_mass == pytest.approx(0.133, rel=0.02)
    assert 0.022 < MazeConfig(ball="hollow").ball_mass < 0.028


@pytest.mark.parametrize("preset", ["paper", "latency"])
def test_saturated_commands_stop_each_axis_at_its_limit(preset):
    env = coplay.parallel_env(preset=preset)
    limit = env.config.limits.max_angle
    env.reset(options={"state": rest_state(0.0, 0.0)})
    for direction in (1.0, -1.0):
        angles = []
        for _ in range(15):
            obs, *_ = env.step({"tilt_x": np.array([direction]), "tilt_y": np.array([-direction])})
            angles.append(obs["tilt_x"][4:6])
            assert np.all(np.abs(obs["tilt_x"][6:8]) <= env.config.limits.max_rate * 1.001)
        angles = np.array(angles)
        assert np.abs(angles).max() <= limit + 1e-4, "never past the limit"
        np.testing.assert_allclose(angles[-1], [direction * limit, -direction * limit], atol=2e-4)


def test_governed_commands_keep_the_angle_inside_the_limit_at_every_physics_step():
    """The governor's claim, checked on MuJoCo's own steps under commands that reverse at random."""
    tray = MujocoTray()
    tray.reset(np.array(rest_state(0.0, 0.0)))
    lim, n = tray.config.limits, tray.config.steps_per_frame
    rng = np.random.default_rng(5)
    angles = []
    for _ in range(80):
        command = rng.choice([-1.0, -0.3, 0.3, 1.0], size=2) * lim.max_rate
        q, v = tray.data.qpos, tray.data.qvel
        tray.data.ctrl[:] = [safe_rate(q[i], v[i], command[i], tray.config.frame_duration, lim) for i in range(2)]
        for _ in range(n):
            mujoco.mj_step(tray.model, tray.data)
            angles.append(tray.data.qpos[:2].copy())
    angles = np.abs(np.array(angles))
    assert angles.max() <= lim.max_angle + 1e-4
    assert angles.max() > lim.max_angle - 2e-3, "the commands did push against the limit"


def test_a_held_axis_stays_put_under_the_ball():
    """Zero rate commanded for a whole trial while the ball rolls about: the tray hardly creeps."""
    tray = MujocoTray()
    tray.reset(np.array(rest_state(-0.15, 0.15, phi=0.08)))
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(200):
        state = tray.apply(0.0, float(rng.choice([-1.0, 1.0]))).state
        worst = max(worst, abs(state[4]))
    assert worst < 1e-4


def test_rate_follows_a_first_order_lag():
    tray = MujocoTray()
    tau = tray.config.limits.response_time
    tray.reset(np.array(rest_state(0.0, 0.0, theta=-0.1, phi=-0.1)))
    state = tray.apply(0.3, 0.0).state  # 0.3 rad/s for 0.2 s stays inside the limit
    expected = 0.3 * (1 - math.exp(-0.2 / tau))
    assert state[6] == pytest.approx(expected, rel=0.01)
    assert state[7] == pytest.approx(0.0, abs=1e-4)


def test_actuation_delay_holds_the_command_back():
    prompt, late = coplay.parallel_env(), coplay.parallel_env(preset="latency")
    for env in (prompt, late):
        env.reset(options={"state": rest_state(0.0, 0.0)})
    push = {"tilt_x": np.array([0.25]), "tilt_y": np.zeros(1)}
    still = {"tilt_x": np.zeros(1), "tilt_y": np.zeros(1)}
    assert prompt.step(push)[0]["tilt_x"][4] > 0.01
    assert late.step(push)[0]["tilt_x"][4] == 0.0, "nothing moves in the first 200 ms"
    theta = late.step(still)[0]["tilt_x"][4]
    # The push arrives 300 ms after it was given and acts for the last 100 ms of the
    # second frame: through the 50 ms lag, 0.25 (t - tau (1 - exp(-t / tau))) at t = 0.1 s.
    tau = late.config.limits.response_time
    assert theta == pytest.approx(0.25 * (0.1 - tau * (1 - math.exp(-0.1 / tau))), rel=0.05)


@pytest.mark.parametrize(
    "start, velocity",
    [
        ((-0.16, 0.0), (1, -1)),  # across the diagonal wall, from the start side
        ((0.12, -0.05), (-1, 1)),  # across it from the goal side
        ((0.1, 0.0), (1, 0)),  # into the east border
        ((-0.1, 0.15), (0, 1)),  # into the north border
        ((0.0, -0.1), (0, -1)),  # into the south border
    ],
)
@pytest.mark.parametrize("offset", [0.0, 0.004, 0.007, 0.012, 0.017])
def test_no_tunnelling_at_twice_the_fastest_ball(start, velocity, offset):
    """Bang-bang play tops out near 1 m/s (benchmarks/physics_validation.py); walls hold at 2 m/s."""
    tray = MujocoTray()
    d = np.array(velocity, float) / np.hypot(*velocity)
    x, y = np.array(start) - offset * d
    tray.reset(np.array([x, y, 2.0 * d[0], 2.0 * d[1], 0, 0, 0, 0]))
    for _ in range(3):
        s = tray.apply(0.0, 0.0).state
    half = tray.config.half_size
    assert abs(s[0]) < half and abs(s[1]) < half
    if velocity == (1, -1):
        assert s[1] > s[0], "still on the start side of the diagonal"
    if velocity == (-1, 1):
        assert s[1] < s[0], "still on the goal side of the diagonal"


def test_goal_radius_and_capture_speed():
    cfg = MazeConfig()
    gx, gy = cfg.goal_position
    env = coplay.parallel_env()

    def first_frame(state):
        env.reset(options={"state": state})
        return env.step({"tilt_x": np.zeros(1), "tilt_y": np.zeros(1)})[4]["tilt_x"]["success"]

    assert first_frame(rest_state(gx + 0.02, gy)), "at rest 2 cm from the centre: over the 2.5 cm hole"
    assert first_frame(rest_state(gx, gy - 0.024))
    assert not first_frame(rest_state(gx + 0.03, gy)), "3 cm away: beside the hole"
    # Rolling fast straight over the hole's centre it does not drop in.
    assert not first_frame(rest_state(gx - 0.04, gy, xd=0.9))
    # Rolling slowly across the hole it drops in, though by the frame's end it would be past it.
    assert first_frame(rest_state(gx - 0.045, gy, xd=0.38))


def test_the_authors_goal_rule():
    env = coplay.parallel_env(preset="authors")
    gx, gy = env.config.goal_position

    def first_frame(state):
        env.reset(options={"state": state})
        return env.step({"tilt_x": np.zeros(1), "tilt_y": np.zeros(1)})[4]["tilt_x"]["success"]

    assert not first_frame(rest_state(gx + 0.015, gy)), "1.5 cm off: outside the authors' 1 cm"
    assert first_frame(rest_state(gx + 0.005, gy))
    assert first_frame(rest_state(gx - 0.04, gy, xd=0.9)), "any speed counts"
