"""The sharded backbone pass as a datatrove pipeline, on the converter's executors (`data.executors`):

    kepler-cache --dataset ... --cache ... --executor local|slurm|ray [--shards N] [--cluster JSON]

The launching process prepares the cache (steps.prepare_cache, under the writer lock), then datatrove runs
`tasks` tasks of `CacheShards`, task `rank` filling the shards `data.shards.owned_shards` gives it; then
`finalize_cache` checks every row and marks the datasets complete. Local and Ray runs finalize in the
launching process once the tasks are back. A Slurm launch returns once its jobs are submitted: the finalize
step is then a one-task job that depends on the shard tasks, and the writer lock is not held while they
queue. The datatrove logs go beside the cache (`<cache>.datatrove_logs/`), so the cache folder holds
exactly what a one-process run writes. Tasks load the backbone from its config (weights path or hub id),
so every node must reach the weights.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

from datatrove.pipeline.base import PipelineStep

from lerobot_kepler.data.executors import check_launch, make_executor
from lerobot_kepler.data.outputs import writer_lock
from lerobot_kepler.model.backbone import FrozenViTBackbone
from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
from lerobot_kepler.training.cache.launch import to_launch_device
from lerobot_kepler.training.cache.manifest import (DEFAULT_SHARD_ROWS, backbone_identity, dataset_roots, is_complete,
                                                    resolve_token_dtype)
from lerobot_kepler.training.cache.steps import cache_shards, finalize_cache, prepare_cache, token_shape


def _config(fields: dict) -> KeplerEncoderConfig:
    return KeplerEncoderConfig(**{k: v for k, v in fields.items() if k != "model_type"})


class CacheShards(PipelineStep):
    """datatrove step: task `rank` of `world_size` fills its token shards of a prepared cache."""

    name = "Kepler cache shards"
    type = "Encoder"

    def __init__(self, cache_dir: str, roots: list[str], config: dict, batch_size: int):
        super().__init__()
        self.cache_dir, self.roots, self.config, self.batch_size = str(cache_dir), [str(r) for r in roots], config, batch_size

    def run(self, data=None, rank: int = 0, world_size: int = 1):
        backbone = to_launch_device(FrozenViTBackbone(_config(self.config)), task=rank)
        rows = cache_shards(self.cache_dir, [Path(r) for r in self.roots], backbone, rank, world_size, self.batch_size, progress=False)
        self.stat_update("rows", value=rows)
        yield from ()


class FinalizeCache(PipelineStep):
    """datatrove step (one task, Slurm): mark the cache complete once every shard is done."""

    name = "Kepler cache finalize"
    type = "Encoder"

    def __init__(self, cache_dir: str, roots: list[str]):
        super().__init__()
        self.cache_dir, self.roots = str(cache_dir), [str(r) for r in roots]

    def run(self, data=None, rank: int = 0, world_size: int = 1):
        finalize_cache(self.cache_dir, [Path(r) for r in self.roots])
        yield from ()


def logs_folder(cache_dir: Path) -> Path:
    return cache_dir.with_name(f"{cache_dir.name}.datatrove_logs")


def run_cache_pipeline(dataset_paths, cache_dir, config: KeplerEncoderConfig, executor: str = "local", tasks: int = 2,
                       workers: int = -1, batch_size: int = 32, shard_rows: int = DEFAULT_SHARD_ROWS,
                       token_dtype: str | None = None, rebuild: bool = False, **cluster) -> Path:
    """Cache `dataset_paths` into `cache_dir` with `tasks` datatrove tasks on `executor`; returns `cache_dir`
    (complete, except after a Slurm launch, whose jobs complete it). `token_dtype`, `rebuild` as in `launch.cache_features`."""
    cache_dir = Path(cache_dir)
    check_launch(executor, cluster)  # a bad setting or a missing sbatch: refused before the manifest is written
    token_dtype = resolve_token_dtype(cache_dir, token_dtype)
    roots = dataset_roots(dataset_paths)
    backbone = FrozenViTBackbone(config)  # here for the identity and token shape the manifest records
    complete = not rebuild and is_complete(cache_dir, roots)
    lock = contextlib.nullcontext() if complete else writer_lock(cache_dir, "feature-cache writer")
    with lock:
        prepare_cache(roots, cache_dir, backbone_identity(backbone), token_shape(backbone), shard_rows, token_dtype, rebuild)
        logs = logs_folder(cache_dir)
        shards = make_executor(executor, [CacheShards(cache_dir, roots, config.to_dict(), batch_size)], tasks, workers,
                               logs / "shards", **cluster)
        if executor == "slurm":
            make_executor(executor, [FinalizeCache(cache_dir, roots)], 1, 1, logs / "finalize", depends=shards, **cluster).run()
            return cache_dir
        shards.run()
        finalize_cache(cache_dir, roots)
    return cache_dir
