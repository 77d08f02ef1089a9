"""`kepler-cache`: precompute the frozen backbone's patch tokens of converted datasets (lerobot_kepler.training.cache).

    kepler-cache --dataset out/rh20t --cache cache/vitb16 [--backbone NAME_OR_WEIGHTS] [--backbone-arch ARCH]
        [--token-dtype float16|bfloat16|int8] [--backbone-precision auto|bf16|fp32|int8]
    torchrun --nproc_per_node N $(which kepler-cache) ...     # the N ranks split the token shards
    kepler-cache ... --executor local|slurm|ray [--shards N] [--cluster JSON]   # datatrove tasks (pipeline.py)

A dataset already cached is checked against what its tokens came from (its video files' sizes and sha256,
its frame timestamps): one replaced or re-converted since is refused, naming it and what changed, unless
--rebuild is given, which recomputes it as a fresh cache would.

Resumable: rerun the same command after a kill (of any rank; the rerun may use another process count).
Prints the cache's bytes per frame. One writer per cache folder (a second one is refused, naming the
first); training runs that only read the cache stay allowed.
"""

from __future__ import annotations

import argparse
import logging

from lerobot_kepler.cli_args import (ArgumentParser, add_backbone_args, add_backbone_precision, add_device, add_executor_args,
                                     add_list, backbone_fields, check_device, positive_int, run_cli)
from lerobot_kepler.data.executors import check_executor_args

TOKEN_DTYPES = ("float16", "bfloat16", "int8")  # token_shards.TOKEN_DTYPES (tests/training/cache/test_steps.py checks), kept here: it imports torch

PROG = "kepler-cache"


def build_parser() -> argparse.ArgumentParser:
    # DEFAULT_SHARD_ROWS lives in manifest.py, which imports torch: the default is resolved after parsing.
    p = ArgumentParser(prog=PROG, description=__doc__)
    add_list(p, "--dataset", required=True, metavar="PATH", help="converted dataset folder(s) or folder(s) of them")
    p.add_argument("--cache", required=True, help="cache folder")
    add_backbone_args(p)
    add_backbone_precision(p)
    p.add_argument("--tiny", action="store_true", help="the KeplerEncoderConfig.tiny() backbone")
    p.add_argument("--batch-size", type=positive_int, default=32, help="frames per backbone forward")
    p.add_argument("--shard-rows", type=positive_int, help="rows per token shard, the unit of work of one task (default 16384, about 4.9 GB per ViT-B/16 fp16 shard)")
    p.add_argument("--token-dtype", choices=TOKEN_DTYPES,
                   help="stored token dtype: float16, bfloat16, or int8 with one scale per token (default: the existing "
                        "cache's, else float16)")
    p.add_argument("--rebuild", action="store_true", help="recompute the datasets whose frames changed since they were "
                   "cached (refused otherwise); unchanged datasets are kept")
    add_executor_args(p, shards_help="datatrove tasks the token shards are split over (with --executor; default 2)",
                      cluster_example='{"partition": "gpu", "gpus_per_task": 1}',
                      executor_help="run the shards as datatrove tasks on this executor (default: this process, or the "
                                    "ranks of a torchrun launch)")
    add_device(p, default=None, what="the backbone (default: this rank's GPU when there is one, else cpu; not with --executor, "
                                      "whose tasks take theirs)")
    p.add_argument("--workers", type=int, default=-1, help="datatrove tasks running at once (with --executor; -1: all)")
    return p


def main(argv=None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s", force=True)
    parser = build_parser()
    a = parser.parse_args(argv)
    check_executor_args(parser, a.executor, a.shards, a.cluster)
    if a.device is not None and a.executor is not None:
        parser.error("--device goes without --executor (each datatrove task runs on the GPU its executor gives it)")

    def work() -> None:
        from lerobot_kepler.data.datasets import find_datasets
        from lerobot_kepler.data.outputs import refuse_inside
        from lerobot_kepler.data.shards import launch_rank
        from lerobot_kepler.model.backbone import FrozenViTBackbone
        from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
        from lerobot_kepler.training.cache.launch import cache_features, to_launch_device
        from lerobot_kepler.training.cache.manifest import DEFAULT_SHARD_ROWS
        from lerobot_kepler.training.cache.reader import bytes_per_frame

        fields = backbone_fields(a.backbone, a.backbone_arch, a.backbone_weights)
        for name in ("backbone_kwargs", "backbone_precision"):
            if getattr(a, name) is not None:
                fields[name] = getattr(a, name)
        config = KeplerEncoderConfig.tiny(**fields) if a.tiny else KeplerEncoderConfig(**fields)
        if a.device is not None:
            check_device("--device", a.device)
        find_datasets(a.dataset)  # before the backbone loads
        refuse_inside(a.cache, "--cache", {"--dataset": a.dataset})
        options = {"batch_size": a.batch_size, "shard_rows": a.shard_rows or DEFAULT_SHARD_ROWS, "token_dtype": a.token_dtype,
                   "rebuild": a.rebuild}
        if a.executor is not None:
            from lerobot_kepler.training.cache.pipeline import run_cache_pipeline

            run_cache_pipeline(a.dataset, a.cache, config, a.executor, a.shards or 2, a.workers, **options, **(a.cluster or {}))
            if a.executor == "slurm":
                print(f"{a.cache}: slurm jobs submitted; they complete the cache (logs in {a.cache}.datatrove_logs)")
                return
        else:
            backbone = FrozenViTBackbone(config)
            backbone = to_launch_device(backbone) if a.device is None else backbone.to(a.device)
            cache_features(a.dataset, a.cache, backbone, **options)
        if launch_rank()[0] == 0:  # one line per run, not per rank
            print(f"{a.cache}: {bytes_per_frame(a.cache):.0f} bytes per frame")

    def resume() -> str:
        from lerobot_kepler.training.cache.reader import resume_point

        return resume_point(a.cache)

    return run_cli(PROG, work, resume)


if __name__ == "__main__":
    raise SystemExit(main())
