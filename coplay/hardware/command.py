"""``coplay lab``: ``calibrate`` the lab from mocap, and ``run`` a live session (see ``coplay.hardware.session``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any


def add_parser(commands: Any) -> None:
    lab = commands.add_parser("lab", help="the real lab: calibrate it, run a live session with the UR10 and OptiTrack")
    steps = lab.add_subparsers(dest="lab_command", required=True)

    run = steps.add_parser("run", help="a live session from a session config (see coplay.hardware.session)")
    run.add_argument("--session", required=True, metavar="FILE", help="the session config (TOML)")
    run.add_argument("--out", metavar="DIR", help="the session's folder (default sessions/PARTICIPANT)")
    run.add_argument("--resume", action="store_true", help="continue the session in --out at its next trial")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    run.set_defaults(run=_run)

    cal = steps.add_parser("calibrate", help="measure the tray frame, the goal and the handheld zeros from mocap")
    cal.add_argument("--mocap-server", default="127.0.0.1", help="Motive's address (default %(default)s)")
    cal.add_argument("--local", default="127.0.0.1", help="this machine's address on Motive's network")
    cal.add_argument("--unicast", action="store_true", help="unicast NatNet instead of multicast")
    cal.add_argument("--command-port", type=int, default=1510)
    cal.add_argument("--data-port", type=int, default=1511)
    cal.add_argument("--axes", default="y-up", choices=["y-up", "z-up"], help="Motive's up axis (default y-up)")
    cal.add_argument("--tray-body", type=int, required=True, help="the tray's rigid-body id in Motive")
    cal.add_argument("--ball-body", type=int, required=True, help="the ball's rigid-body id in Motive")
    cal.add_argument("--handheld", nargs="*", default=[], metavar="SEAT=ID", help="handheld trays: tilt_x=3 tilt_y=4")
    cal.add_argument("--yaw", type=float, default=0.0, help="the tray's x axis from mocap's x, about z (rad)")
    cal.add_argument("--robot", metavar="HOST", help="read the mount from this UR controller's TCP pose at level")
    cal.add_argument("--centre-offset", type=float, nargs=3, default=(0.0, 0.0, 0.0), metavar=("X", "Y", "Z"),
                     help="tray centre minus TCP, in the robot base frame (m)")  # fmt: skip
    cal.add_argument("-o", "--output", required=True, metavar="FILE", help="the calibration file to write")
    cal.set_defaults(run=_calibrate)


def _run(args: argparse.Namespace) -> int:
    from coplay.hardware.session import LabSession, SessionConfig

    config = SessionConfig.load(args.session)
    out = Path(args.out or f"sessions/{config.participant}")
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
        if not sep or seat not in ("tilt_x", "tilt_y") or not body.isdigit():
            raise ValueError(f"--handheld takes SEAT=ID items (tilt_x=3 tilt_y=4), got {item!r}")
        handheld[seat] = int(body)
    return handheld


def _calibrate(args: argparse.Namespace) -> int:
    from coplay.hardware.calibrate import calibrate
    from coplay.hardware.mocap import AxisMap, OptiTrackMocap

    handheld = _handhelds(args.handheld)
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
    print(f"wrote {path}: goal at ({calibration.goal_position[0]:.3f}, {calibration.goal_position[1]:.3f}) m")
    return 0
