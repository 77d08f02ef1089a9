"""CLI: kepler-convert-rh20t (or python -m converters.rh20t) --src <RH20T root | RH20T_cfgN> --out <dir> [--configs 1 3] [--fps 10] [--workers N] [--overwrite]
       [--video-codec fast|baseline|av1] [--executor local|slurm|ray [--shards N] [--cluster JSON]]

With --executor the shards run as datatrove tasks (converters/rh20t/pipeline.py: N shards per
configuration, default --workers; --workers of them at once with the local executor, as many as the cluster
schedules with Slurm and Ray; --cluster holds the executor's settings, lerobot_kepler.data.executors).

Bad input stops before any work with one line `kepler-convert-rh20t: error: ...` (exit 2):
a missing --src, counts < 1, configurations the source lacks, a read-only --out, an --out inside --src,
an --out another converter is writing, or an --out whose rh20t_cfgN was made from other inputs
(replaced only with --overwrite). Ctrl-C exits 130 with one line; the rerun resumes. Each skipped scene is
printed with its reason and file; exit 1 when no scene at all was converted.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys

from converters.rh20t import PROG
from converters.rh20t.flags import add_configs, add_video_codec, configs_of
from lerobot_kepler.cli_args import ArgumentParser, add_executor_args, fail, positive_int, run_cli
from lerobot_kepler.data.executors import check_executor_args

# The conversion itself (av, pandas, LeRobot) is imported once the arguments parse.


def print_skipped(report: dict, cfgs) -> int:
    """One stderr line per skipped scene of `cfgs` (reason and the file it names); returns the number converted."""
    converted = 0
    for scene in report["scenes"]:
        if scene["cfg"] not in cfgs:
            continue
        if scene["status"] == "converted":
            converted += 1
        else:
            print(f"skipped {scene['scene']}: {scene['reason']} ({scene['detail']})", file=sys.stderr)
    return converted


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(prog=PROG, description=__doc__)
    parser.add_argument("--src", required=True, help="RH20T root (holding RH20T_cfgN/) or one RH20T_cfgN folder")
    parser.add_argument("--out", required=True, help="output folder: rh20t_cfgN/, splits.csv, conversion_report.json")
    add_configs(parser, "configurations to convert, e.g. 1 3 (default: all found)")
    parser.add_argument("--fps", type=positive_int, default=10, help="dataset fps written to info.json")
    parser.add_argument("--workers", type=positive_int, default=1, help="parallel shard writers per configuration")
    add_video_codec(parser)
    parser.add_argument("--overwrite", action="store_true",
                        help="replace a finished rh20t_cfgN of --out that was made from other inputs")
    add_executor_args(parser, shards_help="shards (datatrove tasks) per configuration, with --executor (default --workers)",
                      cluster_example='{"partition": "cpu", "cpus_per_task": 4}',
                      executor_help="run the shards as datatrove tasks on this executor")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.configs = configs_of(args)
    check_executor_args(parser, args.executor, args.shards, args.cluster)
    logging.basicConfig(level=logging.WARNING)
    from converters.rh20t.video import quiet_ffmpeg

    quiet_ffmpeg()

    def work() -> int:
        from converters.rh20t.configs import parse_scene_name
        from converters.rh20t.convert import convert, summary
        from converters.rh20t.scenes import find_scenes

        if args.executor is None:
            report = convert(args.src, args.out, configs=args.configs, fps=args.fps, workers=args.workers,
                             encoder=args.video_codec, overwrite=args.overwrite)
        else:
            from converters.rh20t.pipeline import run_pipeline

            report = run_pipeline(args.src, args.out, args.shards or args.workers, configs=args.configs, fps=args.fps,
                                  executor=args.executor, workers=args.workers if args.executor == "local" else -1,
                                  encoder=args.video_codec,
                                  overwrite=args.overwrite, **(args.cluster or {}))
            if report is None:  # Slurm: the jobs are queued; their output is not there yet
                print(f"{PROG}: Slurm jobs submitted (logs in {args.out}/.datatrove_logs/); once they have run, rerun "
                      f"this command to write {args.out}/conversion_report.json and splits.csv")
                return 0
        # This run's configurations (the report also lists earlier runs' ones).
        ran = set(args.configs) if args.configs else {parse_scene_name(p.name)["cfg"] for p in find_scenes(args.src)}
        converted = print_skipped(report, ran)
        print(json.dumps({str(k): v for k, v in summary(report).items()}, indent=1))
        if not converted:
            return fail(PROG, f"nothing converted: every scene of configs {sorted(ran)} in {args.src} was skipped "
                              f"(reasons above and in {args.out}/conversion_report.json)", status=1)
        return 0

    return run_cli(PROG, work, lambda: f"(the finished shards in {args.out}/.rh20t_cfgN.partial/ are kept)")


if __name__ == "__main__":
    raise SystemExit(main())
