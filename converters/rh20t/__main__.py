"""CLI: python -m converters.rh20t --src <RH20T root | RH20T_cfgN> --out <dir> [--configs 1,3] [--fps 10] [--workers N]."""

from __future__ import annotations

import argparse
import json
import logging

from converters.rh20t.convert import convert, summary
from converters.rh20t.video import ENCODERS, quiet_ffmpeg


def parse_configs(text: str | None) -> list[int] | None:
    if not text:
        return None
    try:
        cfgs = sorted({int(part) for part in text.split(",") if part.strip()})
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"--configs wants comma-separated numbers 1..7, got {text!r}") from err
    if any(not 1 <= c <= 7 for c in cfgs):
        raise argparse.ArgumentTypeError(f"--configs wants numbers 1..7, got {text!r}")
    return cfgs


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m converters.rh20t", description=__doc__)
    parser.add_argument("--src", required=True, help="RH20T root (holding RH20T_cfgN/) or one RH20T_cfgN folder")
    parser.add_argument("--out", required=True, help="output folder: rh20t_cfgN/, splits.csv, conversion_report.json")
    parser.add_argument("--configs", type=parse_configs, default=None, help="e.g. 1,3 (default: all found)")
    parser.add_argument("--fps", type=int, default=10, help="dataset fps written to info.json (default 10)")
    parser.add_argument("--workers", type=int, default=1, help="parallel shard writers per configuration")
    parser.add_argument("--encoder", choices=ENCODERS, default="fast", help="video encoder setting (default fast)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    quiet_ffmpeg()
    report = convert(args.src, args.out, configs=args.configs, fps=args.fps, workers=args.workers, encoder=args.encoder)
    print(json.dumps({str(k): v for k, v in summary(report).items()}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
