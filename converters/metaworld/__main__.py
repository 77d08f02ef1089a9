"""`kepler-record-metaworld --task reach-v3 [TASK ...] --episodes N --seed S --out DIR`.

Records scripted-expert demonstrations through the `kepler_metaworld` env and writes one LeRobotDataset
v3 per task under DIR/<task>/, DIR/splits.csv and DIR/record_report.json (expert success rate per task).
Recordings into one DIR merge: other tasks' rows and entries are kept. Interrupted, rerun the same command:
finished tasks are kept and the unfinished one is recorded again.
"""

from __future__ import annotations

import argparse
import sys

from converters.metaworld import PROG
from lerobot_kepler.cli_args import ArgumentParser, add_list, fail, int_at_least, non_negative_int, positive_int, run_cli

# Only light modules above: the recorder (MetaWorld, MuJoCo, LeRobot) is imported once the arguments parse.
RESUME = "(finished tasks are kept; the unfinished one is recorded again)"


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(prog=PROG, description=__doc__)
    add_list(parser, "--task", required=True, metavar="TASK", help="MetaWorld MT1 task(s), e.g. reach-v3")
    parser.add_argument("--episodes", type=positive_int, required=True, help="successful demonstrations kept per task")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="first env seed tried")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--size", type=int_at_least(16), default=128, help="square camera frame size (the env's --env.size)")
    parser.add_argument("--max-steps", type=positive_int, default=500, help="steps before an expert attempt counts as failed")
    parser.add_argument("--max-attempts", type=positive_int, default=None, help="seeds tried per task (default 3 * episodes + 10)")
    parser.add_argument("--overwrite", action="store_true", help="replace existing task datasets")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def work() -> int:
        from converters.metaworld.record import RecordConfig, record

        cfg = RecordConfig(tasks=args.task, episodes=args.episodes, seed=args.seed, out=args.out, size=args.size,
                           max_steps=args.max_steps, max_attempts=args.max_attempts, overwrite=args.overwrite,
                           progress=not args.no_progress)
        try:
            report = record(cfg)
        except RuntimeError as err:  # the expert succeeded on too few seeds
            return fail(PROG, str(err))
        entries = {t["task"]: t for t in report["tasks"]}
        for t in (entries[task] for task in cfg.tasks):
            print(f"{t['task']}: kept {t['episodes']} demos ({t['frames']} frames, {t['mean_steps']:.0f} steps/episode); "
                  f"expert success {t['expert_successes']}/{t['expert_attempts']} = {t['expert_success_rate']:.2f}")
        print(f"splits: {report['splits']} -> {args.out}/splits.csv")
        return 0

    return run_cli(PROG, work, resume=lambda: RESUME)


if __name__ == "__main__":
    sys.exit(main())
