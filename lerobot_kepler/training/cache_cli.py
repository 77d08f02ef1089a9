"""`kepler-cache`: precompute the frozen backbone's patch tokens of converted datasets (see cache.py).

    kepler-cache --dataset out/rh20t --cache cache/vitb16 [--backbone NAME_OR_WEIGHTS] [--backbone-arch ARCH]

Resumable: rerun the same command after a kill. Prints the cache's bytes per frame. One writer per cache
folder (a second one is refused, naming the first); training runs that only read the cache stay allowed.
"""

from __future__ import annotations

import argparse
import logging

from lerobot_kepler.cli_args import json_object, positive_int, run_cli
from lerobot_kepler.training.cli import backbone_fields

PROG = "kepler-cache"


def build_parser() -> argparse.ArgumentParser:
    # DEFAULT_SHARD_ROWS lives in cache.py, which imports torch: the default is resolved after parsing.
    p = argparse.ArgumentParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", nargs="+", required=True, metavar="PATH", help="converted dataset folder(s) or folder(s) of them")
    p.add_argument("--cache", required=True, help="cache folder")
    p.add_argument("--backbone", help="timm name, or weights (.safetensors file, folder, hub repo id); see kepler-train")
    p.add_argument("--backbone-arch", default="vit_base_patch16_224")
    p.add_argument("--backbone-weights")
    p.add_argument("--backbone-kwargs", type=json_object)
    p.add_argument("--tiny", action="store_true", help="the KeplerEncoderConfig.tiny() backbone")
    p.add_argument("--batch-size", type=positive_int, default=32, help="frames per backbone forward")
    p.add_argument("--shard-rows", type=positive_int, help="rows per token shard (default cache.DEFAULT_SHARD_ROWS)")
    return p


def main(argv=None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s", force=True)
    a = build_parser().parse_args(argv)

    def work() -> None:
        from lerobot_kepler.data.datasets import find_datasets
        from lerobot_kepler.data.outputs import refuse_inside
        from lerobot_kepler.model.backbone import FrozenViTBackbone
        from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
        from lerobot_kepler.training.cache import DEFAULT_SHARD_ROWS, bytes_per_frame, cache_features

        fields = backbone_fields(a.backbone, a.backbone_arch, a.backbone_weights)
        if a.backbone_kwargs is not None:
            fields["backbone_kwargs"] = a.backbone_kwargs
        config = KeplerEncoderConfig.tiny(**fields) if a.tiny else KeplerEncoderConfig(**fields)
        find_datasets(a.dataset)  # before the backbone loads
        refuse_inside(a.cache, "--cache", {"--dataset": a.dataset})
        cache_features(a.dataset, a.cache, FrozenViTBackbone(config), batch_size=a.batch_size,
                       shard_rows=a.shard_rows or DEFAULT_SHARD_ROWS)
        print(f"{a.cache}: {bytes_per_frame(a.cache):.0f} bytes per frame")

    def resume() -> str:
        from lerobot_kepler.training.cache import resume_point

        return resume_point(a.cache)

    return run_cli(PROG, work, resume)


if __name__ == "__main__":
    raise SystemExit(main())
