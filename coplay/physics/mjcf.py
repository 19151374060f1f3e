"""The MJCF model of the tray, built from a MazeConfig.

The tray hangs on two nested hinges through the centre of its floor's top
surface: ``theta`` about the world x axis, then ``phi`` about the tray's own
y axis, so the tray's orientation is Rx(theta) Ry(phi). Each hinge has a heavy
armature, so the ball's weight does not disturb it, and a velocity servo with
gain armature / response_time, so its rate follows the command as a
first-order lag (``coplay.physics.drive``). Walls and floor are boxes; the goal
hole is drawn, not cut: whether the ball is in it is the capture rule of
``MujocoTray``.
"""

from __future__ import annotations

import math

from coplay.core.config import MazeConfig

# Heavy, so the ball's torque on a hinge (about 0.07 N m) barely moves the rate
# servo: a held axis creeps by about 1e-5 rad over a 40 s trial, and one held
# at its limit stays within 1e-6 rad of it.
ARMATURE = 10000.0  # kg m^2
# The tray frames carry no mass of their own: the armature is the drive's inertia.
NEGLIGIBLE_INERTIAL = 'mass="1e-4" diaginertia="1e-7 1e-7 1e-7"'


# The governor keeps each axis inside max_angle; what the ball's torque can add
# through the servo is under 1e-5 rad. The joint's hard range, and the bound of
# the observation space, sit this far outside the limit.
ANGLE_MARGIN = 2e-3  # rad


def angle_bound(config: MazeConfig) -> float:
    """Largest tray angle (rad) the simulated tray can reach: the limit plus a small margin."""
    return config.limits.max_angle + ANGLE_MARGIN


def ball_inertia(config: MazeConfig) -> float:
    """Moment of inertia of the ball about its centre (kg m^2): solid or thick shell."""
    r = config.ball_radius
    inner = 0.0 if config.ball == "solid" else r - config.shell_thickness
    return 8 / 15 * math.pi * config.ball_density * (r**5 - inner**5)


def _box(
    name: str, size: tuple[float, float, float], pos: tuple[float, float, float], yaw: float = 0.0, cls: str = "wall"
) -> str:
    s = " ".join(f"{v:.9g}" for v in size)
    p = " ".join(f"{v:.9g}" for v in pos)
    return f'<geom name="{name}" class="{cls}" type="box" size="{s}" pos="{p}" euler="0 0 {yaw:.12g}"/>'


def _solid_geoms(config: MazeConfig) -> list[str]:
    half, b, h = config.half_size, config.border_thickness, config.wall_height
    span = half + b
    geoms = [
        _box("floor", (span, span, 0.005), (0, 0, -0.005), cls="floor"),
        _box("wall_east", (b / 2, span, h / 2), (half + b / 2, 0, h / 2)),
        _box("wall_west", (b / 2, span, h / 2), (-half - b / 2, 0, h / 2)),
        _box("wall_north", (span, b / 2, h / 2), (0, half + b / 2, h / 2)),
        _box("wall_south", (span, b / 2, h / 2), (0, -half - b / 2, h / 2)),
    ]
    t = config.inner_wall_thickness
    for i, (x0, y0, x1, y1) in enumerate(config.walls):
        length = math.hypot(x1 - x0, y1 - y0)
        yaw = math.atan2(y1 - y0, x1 - x0)
        geoms.append(_box(f"inner_{i}", (length / 2, t / 2, h / 2), ((x0 + x1) / 2, (y0 + y1) / 2, h / 2), yaw))
    return geoms


def build_mjcf(config: MazeConfig, render_size: int = 480) -> str:
    """The MJCF text of the maze described by ``config``."""
    lim = config.limits
    r = config.ball_radius
    gx, gy = config.goal_position
    bound = angle_bound(config)
    kv = ARMATURE / lim.response_time
    slide, torsion, roll = config.friction
    inertia = ball_inertia(config)
    mass = config.ball_mass
    span = config.half_size + config.border_thickness
    cam_height = 1.0
    fovy = math.degrees(2 * math.atan(span * 1.04 / cam_height))
    solids = _solid_geoms(config)
    walls = "\n        ".join(solids)
    # The ball touches only the tray's floor and walls: explicit pairs skip the
    # broad phase (about 5% of a step) and set the contact's friction exactly.
    names = [g.split('"')[1] for g in solids]
    pair_friction = f"{slide:.9g} {slide:.9g} {torsion:.9g} {roll:.9g} {roll:.9g}"
    pairs = "\n    ".join(f'<pair geom1="ball" geom2="{n}" condim="6" friction="{pair_friction}"/>' for n in names)
    return f"""<mujoco model="coplay_maze">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{config.timestep:.9g}" integrator="implicitfast" cone="elliptic" impratio="{config.impratio:.9g}" solver="Newton"/>
  <visual>
    <global offwidth="{render_size}" offheight="{render_size}"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.45 0.45 0.45" specular="0.05 0.05 0.05"/>
  </visual>
  <asset>
    <material name="cardboard" rgba="0.80 0.66 0.46 1"/>
    <material name="wall" rgba="0.55 0.40 0.25 1"/>
    <material name="hole" rgba="0.05 0.05 0.05 1"/>
    <material name="ball" rgba="0.55 0.80 0.95 0.85" specular="0.8" shininess="0.9"/>
  </asset>
  <default>
    <geom contype="0" conaffinity="0"/>
    <default class="floor"><geom material="cardboard"/></default>
    <default class="wall"><geom material="wall"/></default>
  </default>
  <worldbody>
    <camera name="top" pos="0 0 {cam_height}" xyaxes="1 0 0 0 1 0" fovy="{fovy:.6g}"/>
    <light pos="0 0 1.5" dir="0 0 -1" diffuse="0.4 0.4 0.4"/>
    <body name="gimbal">
      <joint name="theta" type="hinge" axis="1 0 0" armature="{ARMATURE}" range="{-bound:.9g} {bound:.9g}"/>
      <inertial pos="0 0 0" {NEGLIGIBLE_INERTIAL}/>
      <body name="tray">
        <joint name="phi" type="hinge" axis="0 1 0" armature="{ARMATURE}" range="{-bound:.9g} {bound:.9g}"/>
        <inertial pos="0 0 0" {NEGLIGIBLE_INERTIAL}/>
        {walls}
        <geom name="hole" type="cylinder" size="{config.goal_radius:.9g} 0.0005" pos="{gx:.9g} {gy:.9g} 0.0005" material="hole"/>
      </body>
    </body>
    <body name="ball" pos="0 0 {r:.9g}">
      <freejoint name="ball"/>
      <inertial pos="0 0 0" mass="{mass:.9g}" diaginertia="{inertia:.9g} {inertia:.9g} {inertia:.9g}"/>
      <geom name="ball" type="sphere" size="{r:.9g}" condim="6" material="ball"/>
    </body>
  </worldbody>
  <contact>
    {pairs}
  </contact>
  <actuator>
    <velocity name="theta" joint="theta" kv="{kv:.9g}" ctrlrange="{-lim.max_rate:.9g} {lim.max_rate:.9g}"/>
    <velocity name="phi" joint="phi" kv="{kv:.9g}" ctrlrange="{-lim.max_rate:.9g} {lim.max_rate:.9g}"/>
  </actuator>
</mujoco>
"""
