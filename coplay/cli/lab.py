"""``coplay lab``: ``calibrate`` the lab from mocap, and ``run`` a live session (see ``coplay.lab.session``)."""

from __future__ import annotations

import argparse
import sys
import tomllib
from typing import Any

from coplay.cli.arguments import check_output_file, check_output_folder, integer, number, port
from coplay.core.errors import ConfigError
from coplay.core.files import read_text
from coplay.env import SEATS

BODY = integer(0, 2**31 - 1)  # a rigid body's streaming id in Motive
AXES = ("y-up", "z-up")


def add_parser(commands: Any) -> None:
    lab = commands.add_parser("lab", help="the real lab: calibrate it, run a live session with the UR10 and OptiTrack")
    steps = lab.add_subparsers(dest="lab_command", required=True, metavar="STEP")

    run = steps.add_parser("run", help="a live session from a session config (see coplay.lab.session)")
    run.add_argument("--session", required=True, metavar="FILE", help="the session config (TOML)")
    run.add_argument("--out", metavar="DIR", help="the session's folder (default sessions/PARTICIPANT)")
    run.add_argument("--resume", action="store_true", help="continue the session in --out at its next trial")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    run.set_defaults(run=_run)

    cal = steps.add_parser("calibrate", help="measure the tray frame, the goal and the handheld zeros from mocap")
    cal.add_argument("--mocap-server", default="127.0.0.1", help="Motive's address (default %(default)s)")
    cal.add_argument("--local", default="127.0.0.1", help="this machine's address on Motive's network")
    cal.add_argument("--unicast", action="store_true", help="unicast NatNet instead of multicast")
    cal.add_argument("--command-port", type=port, default=1510)
    cal.add_argument("--data-port", type=port, default=1511)
    cal.add_argument("--axes", default=AXES[0], choices=AXES, help="Motive's up axis (default %(default)s)")
    cal.add_argument("--tray-body", type=BODY, required=True, help="the tray's rigid-body id in Motive")
    cal.add_argument("--ball-body", type=BODY, required=True, help="the ball's rigid-body id in Motive")
    cal.add_argument("--handheld", nargs="*", default=[], metavar="SEAT=ID", help="handheld trays: tilt_x=3 tilt_y=4")
    cal.add_argument("--yaw", type=number(low=-7.0, high=7.0), default=0.0,
                     help="the tray's x axis from mocap's x, about z (rad)")  # fmt: skip
    cal.add_argument("--robot", metavar="HOST", help="read the mount from this UR controller's TCP pose at level")
    cal.add_argument("--centre-offset", type=number(low=-2.0, high=2.0), nargs=3, default=(0.0, 0.0, 0.0),
                     metavar=("X", "Y", "Z"), help="tray centre minus TCP, in the robot base frame (m)")  # fmt: skip
    cal.add_argument("-o", "--output", required=True, metavar="FILE", help="the calibration file to write")
    cal.set_defaults(run=_calibrate)


def _run(args: argparse.Namespace) -> int:
    from coplay.lab.session import LabSession, SessionConfig

    # A file that is not TOML is refused here with its name; what it must say, SessionConfig checks.
    read_text(args.session, "session config", tomllib.loads, corrupt=(tomllib.TOMLDecodeError,),
              problem="not valid TOML", error=ConfigError)  # fmt: skip
    config = SessionConfig.load(args.session)
    out = check_output_folder(args.out or f"sessions/{config.participant}", "--out")
    session = LabSession(config, out, progress=not args.no_progress)
    print(f"coplay lab: {config.participant} in {config.human_seat}, {config.protocol} -> {out}", file=sys.stderr)
    from coplay.hardware.real_tray import TrayFault
    from coplay.hardware.realtime import RealtimeFailed
    from coplay.hardware.robot import RobotStopped

    try:
        history = session.run(resume=args.resume)
    except (TrayFault, RobotStopped, RealtimeFailed) as fault:  # the robot is stopped by now; say why, no traceback
        print(f"coplay lab: stopped: {fault} (log: {out / 'lab.log'})", file=sys.stderr)
        return 2
    wins = sum(bool(r["success"]) for r in history if r["kind"] == "train")
    print(f"coplay lab: done, {wins} successes; recording in {out / 'recording'}", file=sys.stderr)
    return 0


def _handhelds(items: list[str]) -> dict[str, int]:
    handheld = {}
    for item in items:
        seat, sep, body = item.partition("=")
        if not sep or seat not in SEATS or not body.isdigit() or int(body) >= 2**31:
            example = " ".join(f"{s}={3 + i}" for i, s in enumerate(SEATS))
            raise ConfigError(f"--handheld takes SEAT=ID items ({example}), got {item!r}")
        if seat in handheld:
            raise ConfigError(f"--handheld names {seat} twice")
        handheld[seat] = int(body)
    return handheld


def _calibrate(args: argparse.Namespace) -> int:
    handheld = _handhelds(args.handheld)
    ids = [args.tray_body, args.ball_body, *handheld.values()]
    if len(set(ids)) != len(ids):
        raise ConfigError(f"--tray-body, --ball-body and --handheld must be different bodies, got ids {ids}")
    if args.command_port == args.data_port:
        raise ConfigError(f"--command-port and --data-port must differ, both are {args.command_port}")
    check_output_file(args.output, "-o")
    from coplay.hardware.calibrate import calibrate
    from coplay.hardware.mocap import AxisMap, OptiTrackMocap

    axes = AxisMap.y_up() if args.axes == "y-up" else AxisMap.z_up()
    tcp_pose = None
    if args.robot:
        import rtde_receive

        receive = rtde_receive.RTDEReceiveInterface(args.robot)
        tcp_pose = list(receive.getActualTCPPose())
        receive.disconnect()
    mocap = OptiTrackMocap(args.mocap_server, args.local, multicast=not args.unicast, command_port=args.command_port,
                           data_port=args.data_port, axes=axes)  # fmt: skip
    with mocap.start():
        calibration = calibrate(
            mocap, tray_body=args.tray_body, ball_body=args.ball_body, handheld_bodies=handheld, yaw=args.yaw,
            tcp_pose=tcp_pose, centre_offset=args.centre_offset, axes=axes.to_dict(),
        )  # fmt: skip
    path = calibration.save(args.output)
    goal = calibration.goal_position
    print(f"wrote {path}: " + ("no goal measured" if goal is None else f"goal at ({goal[0]:.3f}, {goal[1]:.3f}) m"))
    return 0
