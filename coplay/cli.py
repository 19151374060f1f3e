"""The ``coplay`` command."""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

from coplay.config import PRESETS


def _play(args: argparse.Namespace) -> int:
    from coplay.env import MazeEnv
    from coplay.play import iter_trials
    from coplay.rendering import save_frames
    from partners import make_partner

    env = MazeEnv(preset=args.preset, render_mode=None if args.no_render else "rgb_array", render_size=args.size)
    partners = {"tilt_x": make_partner(args.tilt_x, env.config), "tilt_y": make_partner(args.tilt_y, env.config)}
    frames = []

    def capture(env: MazeEnv, trial: int) -> None:
        if trial == 0 and not args.no_render:
            frames.append(env.render())

    print(f"coplay play: preset {args.preset}, tilt_x = {partners['tilt_x'].name}, tilt_y = {partners['tilt_y'].name}")
    print(f"{'trial':>5} {'corner':>6} {'frames':>6} {'score':>5}  result")

    results = []
    for r in iter_trials(env, partners, args.trials, seed=args.seed, on_step=capture):
        print(
            f"{r.trial:>5} {str(r.start_corner):>6} {r.frames:>6} {r.score:>5}  {'goal' if r.success else 'timeout'}",
            flush=True,
        )
        results.append(r)
    scores = [r.score for r in results]
    if scores:
        wins = sum(r.success for r in results)
        print(f"mean score {statistics.fmean(scores):.1f}, success {wins}/{len(results)}")
    if frames:
        out = Path(args.out)
        gif = save_frames(frames, out / "trial_000.gif", fps=env.metadata["render_fps"])
        strip = save_frames(frames[:: max(1, len(frames) // 8)][:8], out / "trial_000_strip.png")
        print(f"saved {gif} ({len(frames)} frames) and {strip}")
    env.close()
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="coplay", description="The collaborative maze: play, train and analyse.")
    commands = parser.add_subparsers(dest="command", required=True)

    play = commands.add_parser("play", help="play simulated trials with a partner in each seat")
    play.add_argument(
        "--tilt-x",
        default="waypoint:noise=0.1",
        help="partner for tilt_x (theta): zero, random, waypoint[:noise=X] (default %(default)s)",
    )
    play.add_argument("--tilt-y", default="waypoint:noise=0.1", help="partner for tilt_y (phi) (default %(default)s)")
    play.add_argument("--trials", type=int, default=6, help="number of trials (default %(default)s)")
    play.add_argument("--preset", default="paper", choices=sorted(PRESETS), help="maze variant (default %(default)s)")
    play.add_argument("--seed", type=int, default=0, help="seed of the session (default %(default)s)")
    play.add_argument("--out", default="coplay-out", help="folder for the rendered trial (default %(default)s)")
    play.add_argument("--size", type=int, default=320, help="rendered picture size in pixels (default %(default)s)")
    play.add_argument("--no-render", action="store_true", help="do not render the first trial")
    play.set_defaults(run=_play)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except ValueError as error:
        print(f"coplay {args.command}: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
