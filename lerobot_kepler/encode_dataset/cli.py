"""Command line of `kepler-encode-dataset` (see the package docstring)."""

from __future__ import annotations

import argparse
import logging

from lerobot_kepler.cli_args import ArgumentParser, add_device, check_device, run_cli
from lerobot_kepler.data.shards import launch_rank
from lerobot_kepler.encode_dataset.plan import DEFAULT_FEATURE, DEFAULT_SHARD_ROWS, PROG, make_plan
from lerobot_kepler.spec.features import KEPLER_PATCH_GRID, KEPLER_TOKENS
from lerobot_kepler.spec.latents import EXPORTED


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog=PROG, description="Add a frozen Kepler latent as a feature of a LeRobot dataset.")
    p.add_argument("--dataset", required=True, help="source LeRobotDataset v3 folder (meta/info.json)")
    p.add_argument("--encoder", required=True, help="Kepler encoder folder (save_pretrained) or hub repo id")
    p.add_argument("--revision", default=None, help="hub revision (branch, tag, commit) of --encoder")
    p.add_argument("--out", required=True, help="new dataset folder to write")
    p.add_argument("--camera", default=None, help="video feature to encode (default: the only one)")
    p.add_argument("--as", dest="feature", default=DEFAULT_FEATURE, help="name of the new feature")
    p.add_argument("--latent", default="z_v", choices=sorted(EXPORTED), help="z_v: vision only; z: all modalities; z_state: vision hidden")
    p.add_argument("--tokens", action="store_true",
                   help=f"also write {KEPLER_TOKENS} [M, d]: the M query outputs that z_v is the mean of")
    p.add_argument("--patch-grid", metavar="K", default=None,
                   help=f"also write {KEPLER_PATCH_GRID} [K*K, D_v]: the backbone's patch tokens pooled to K x K (K >= 1, dividing the patch grid)")
    p.add_argument("--drop-cameras", action="store_true", help="leave the video features out, so training reads no video")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out, or an existing feature named by --as")
    p.add_argument("--batch-size", type=int, default=32, help="frames per encoder call (>= 1)")
    add_device(p, what="the encoder (under torchrun, cuda is each rank's LOCAL_RANK GPU)")
    p.add_argument("--shard-rows", type=int, default=DEFAULT_SHARD_ROWS,
                   help="rows per unit of work (>= 1); torchrun ranks split the shards")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)  # plan, cli_args and spec are light: a typo stops before torch loads
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    plans = []

    def work() -> None:
        plan = make_plan(args.dataset, args.encoder, args.out, camera=args.camera, feature=args.feature,
                         latent=args.latent, drop_cameras=args.drop_cameras, overwrite=args.overwrite,
                         revision=args.revision, batch_size=args.batch_size, device=args.device, shard_rows=args.shard_rows,
                         tokens=args.tokens, patch_grid=args.patch_grid)
        check_device("--device", args.device)
        plans.append(plan)
        from lerobot_kepler.encode_dataset.run import run  # heavy imports only once the arguments are good

        out = run(plan)
        if launch_rank()[0] == 0:  # one line per run, not per rank
            print(out)

    def resume() -> str:
        from lerobot_kepler.encode_dataset.run import resume_point

        return resume_point(plans[0]) if plans else ""

    return run_cli(PROG, work, resume)


if __name__ == "__main__":
    raise SystemExit(main())
