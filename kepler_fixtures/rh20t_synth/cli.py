"""`kepler-synth-rh20t` (and `python -m kepler_fixtures.rh20t_synth`): the synthetic corpus's command line."""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path

import kepler_fixtures.rh20t_synth as package
from converters.rh20t.configs import CONFIGS, config_number
from kepler_fixtures.rh20t_synth.traps import TRAPS
from lerobot_kepler.cli_args import ArgumentParser, add_list, non_negative_int, positive_int

# Only light modules above: the generator (its renderer, torch) is imported once the arguments parse.
PROG = "kepler-synth-rh20t"


def _parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--image-size {text!r}: expected WxH, e.g. 128x96") from None
    return w, h


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(prog=PROG, description=package.__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="corpus root (RH20T_cfgN/ folders go here)")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="seed of every scene's motion and noise")
    add_list(parser, "--configs", item_type=config_number, commas=True, default=list(CONFIGS), metavar="N",
             help="configurations to generate, e.g. 1 3")
    parser.add_argument("--scenes-per-config", type=positive_int, default=2, help="scenes per configuration")
    parser.add_argument("--frames", type=positive_int, default=30, help="camera ticks per camera and scene")
    add_list(parser, "--traps", commas=True, default=["default"], metavar="TRAP",
             help=f"default, none, or trap names of {' '.join(TRAPS)}")
    parser.add_argument("--image-size", type=_parse_size, default=(128, 96), metavar="WxH", help="frame size WxH, both even")
    parser.add_argument("--humans-per-config", type=non_negative_int, default=1, help="first scenes per configuration that get a `_human` twin")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    traps = args.traps[0] if args.traps in (["default"], ["none"]) else args.traps
    from kepler_fixtures.rh20t_synth.corpus import MANIFEST_NAME, generate_corpus

    start = time.perf_counter()
    try:
        folders = generate_corpus(
            args.out, args.seed, configs=sorted(set(args.configs)),
            scenes_per_config=args.scenes_per_config, frames_per_scene=args.frames, traps=traps,
            image_size=args.image_size, human_per_config=args.humans_per_config,
        )
    except ValueError as err:
        parser.error(str(err))
    print(f"wrote {len(folders)} scenes and {MANIFEST_NAME} to {args.out} in {time.perf_counter() - start:.1f}s")
    return 0
