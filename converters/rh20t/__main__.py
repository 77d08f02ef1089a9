"""CLI: python -m converters.rh20t --src <RH20T root | RH20T_cfgN> --out <dir> [--configs 1,3] [--fps 10] [--workers N] [--overwrite].

Bad input stops before any work with one line `python -m converters.rh20t: error: ...` (exit 2):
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

from converters.rh20t.video import ENCODERS, quiet_ffmpeg
from lerobot_kepler.cli_args import fail, positive_int, run_cli

# The conversion itself (pandas, LeRobot) is imported once the arguments parse: a typo costs no more than av.

PROG = "python -m converters.rh20t"


def parse_configs(text: str | None) -> list[int] | None:
    if text is None:
        return None
    try:
        cfgs = sorted({int(part) for part in text.split(",") if part.strip()})
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"wants comma-separated numbers 1..7, got {text!r}") from err
    if not cfgs:
        raise argparse.ArgumentTypeError(f"names no configuration, got {text!r} (e.g. --configs 1,3)")
    if any(not 1 <= c <= 7 for c in cfgs):
        raise argparse.ArgumentTypeError(f"wants numbers 1..7, got {text!r}")
    return cfgs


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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--src", required=True, help="RH20T root (holding RH20T_cfgN/) or one RH20T_cfgN folder")
    parser.add_argument("--out", required=True, help="output folder: rh20t_cfgN/, splits.csv, conversion_report.json")
    parser.add_argument("--configs", type=parse_configs, default=None, help="e.g. 1,3 (default: all found)")
    parser.add_argument("--fps", type=positive_int, default=10, help="dataset fps written to info.json (default 10)")
    parser.add_argument("--workers", type=positive_int, default=1, help="parallel shard writers per configuration")
    parser.add_argument("--encoder", choices=ENCODERS, default="fast", help="video encoder setting (default fast)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace a finished rh20t_cfgN of --out that was made from other inputs")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    quiet_ffmpeg()

    def work() -> int:
        from converters.rh20t.configs import parse_scene_name
        from converters.rh20t.convert import convert, summary
        from converters.rh20t.scenes import find_scenes

        report = convert(args.src, args.out, configs=args.configs, fps=args.fps, workers=args.workers,
                         encoder=args.encoder, overwrite=args.overwrite)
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
