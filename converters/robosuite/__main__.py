"""`python -m converters.robosuite --robot Panda UR5e IIWA Kinova3 --task Lift Door Wipe --episodes N --seed S --out DIR`.

Records scripted contact-rich episodes in robosuite (real contact physics, each arm's wrist F/T sensor) and
writes one LeRobotDataset v3 per (arm, task) under DIR/<arm>_<task>/, DIR/splits.csv (a group split by
scene) and DIR/record_report.json (per episode: seed, success, score; per dataset: speed and F/T at
contact). Recordings into one DIR merge. A rerun with a larger --episodes extends every dataset by the next
seeds; interrupted, rerun the same command: recorded episodes are kept and the checkpoint under way (at most
2 episodes of one dataset) is recorded again.
"""

from __future__ import annotations

import argparse
import sys

from converters.robosuite import PROG
from lerobot_kepler.cli_args import ArgumentParser, add_list, non_negative_int, run_cli

# Only light modules above: robosuite, MuJoCo and LeRobot are imported once the arguments are checked.
RESUME = "(recorded episodes are kept; the checkpoint under way is recorded again)"


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(prog=PROG, description=__doc__)
    add_list(parser, "--robot", required=True, metavar="ARM", help="arms: Panda UR5e IIWA Kinova3")
    add_list(parser, "--task", required=True, metavar="TASK", help="robosuite tasks: Lift Door Wipe")
    # counts are checked by RecordConfig, so a bad value is one line `prog: error: ...` like a bad name
    parser.add_argument("--episodes", required=True, help="episodes (scenes, seeds S .. S+N-1) per arm and task")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="first scene seed")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--size", default="96", help="square camera frame size (pixels, >= 16)")
    parser.add_argument("--overwrite", action="store_true", help="replace datasets already recorded (without it: keep or extend them)")
    parser.add_argument("--minutes", help="start no checkpoint (2 episodes of one dataset) after this many minutes; "
                                           "a rerun extends the datasets")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def _count(flag: str, text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"{flag} {text!r}: wants an integer") from None


def _number(flag: str, text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"{flag} {text!r}: wants a number") from None


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def work() -> int:
        from converters.robosuite.record import RecordConfig, record

        cfg = RecordConfig(robots=args.robot, tasks=args.task, episodes=_count("--episodes", args.episodes),
                           seed=args.seed, out=args.out, size=_count("--size", args.size),
                           overwrite=args.overwrite, progress=not args.no_progress,
                           minutes=None if args.minutes is None else _number("--minutes", args.minutes))
        report = record(cfg)
        entries = {d["dataset"]: d for d in report["datasets"]}
        for name, _, _ in cfg.datasets():
            if name not in entries:  # --minutes spent before its first checkpoint
                print(f"{name}: not recorded yet")
                continue
            d = entries[name]
            contact = d["ft_norm"]["contact"]["median_N"]
            print(f"{name}: {len(d['episodes'])} episodes, {d['frames']} frames ({d['frames_per_s']:.1f} frames/s); "
                  f"success {d['successes']}/{len(d['episodes'])}; |F| median at contact "
                  f"{'-' if contact is None else f'{contact:.1f}'} N, free {d['ft_norm']['free']['median_N']:.2f} N")
        print(f"splits: {report['splits']} -> {args.out}/splits.csv")
        return 0

    return run_cli(PROG, work, resume=lambda: RESUME)


if __name__ == "__main__":
    sys.exit(main())
