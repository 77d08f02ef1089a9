"""The RH20T converter's own options, shared by its two command lines (kepler-convert-rh20t and
`python -m converters.rh20t.pipeline`). Light: `--help` of either loads no codec and no dataset code."""

from __future__ import annotations

import argparse

from converters.rh20t.configs import config_number
from converters.rh20t.video import ENCODERS
from lerobot_kepler.cli_args import add_list


def add_configs(parser: argparse.ArgumentParser, help: str) -> None:
    """--configs: RH20T configuration numbers 1..7, space-separated (comma-separated: deprecated)."""
    add_list(parser, "--configs", item_type=config_number, commas=True, metavar="N", help=help)


def add_video_codec(parser: argparse.ArgumentParser) -> None:
    """--video-codec: the converter's video encoder setting (--encoder is its old spelling; every other tool's
    --encoder is a Kepler encoder folder)."""
    parser.add_argument("--video-codec", choices=ENCODERS, default="fast", help="video encoder setting of the written videos")
    parser.deprecate("--encoder", "--video-codec")


def configs_of(args: argparse.Namespace) -> list[int] | None:
    """--configs as the converter reads them: sorted, each once (None: every configuration found)."""
    return sorted(set(args.configs)) if args.configs else None
