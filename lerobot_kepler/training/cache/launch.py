"""`cache_features`: a feature cache in one process, or across the ranks of a torchrun / accelerate launch
(RANK, WORLD_SIZE: rank 0 prepares and finalizes, each rank fills its shards; steps.py), and the backbone of
each process on its GPU.

Faults: one writer at a time (`data.outputs.writer_lock` on the cache folder, held by the process that
prepares, taken only when something is left to compute, so runs reading a complete cache never wait). A
rank that fails hands its error to every rank (`data.shards.on_all_ranks`), so none waits forever for it.
"""

from __future__ import annotations

import contextlib
import logging
import os
from datetime import timedelta
from pathlib import Path

import torch

from lerobot_kepler.model.backbone import FrozenViTBackbone
from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig

from lerobot_kepler.data.outputs import writer_lock
from lerobot_kepler.data.shards import launch_rank, on_all_ranks, process_group
from lerobot_kepler.training.cache.manifest import (DEFAULT_SHARD_ROWS, backbone_identity, dataset_roots, is_complete,
                                                    resolve_token_dtype)
from lerobot_kepler.training.cache.reader import bytes_per_frame
from lerobot_kepler.training.cache.steps import cache_shards, finalize_cache, prepare_cache, token_shape

logger = logging.getLogger(__name__)

# The ranks wait for each other twice: while rank 0 prepares (rows.npz of every dataset) and until the
# slowest rank has filled its shards. Both can take hours on a corpus like RH20T; torch's default is 30 min.
COLLECTIVE_TIMEOUT = timedelta(hours=12)


def load_backbone(backbone):
    """A backbone from a `KeplerEncoderConfig` (None = the paper's ViT-B/16), or `backbone` itself."""
    if backbone is None or isinstance(backbone, KeplerEncoderConfig):
        return FrozenViTBackbone(backbone or KeplerEncoderConfig())
    return backbone


def to_launch_device(backbone, task: int | None = None):
    """`backbone` on this process's GPU when it has one: a torchrun rank's LOCAL_RANK; a datatrove task's
    first visible one where Slurm or Ray set CUDA_VISIBLE_DEVICES per task, else (the local executor sets
    neither) GPU `task` modulo the GPUs, so local tasks spread over them. Frames are moved by the backbone."""
    if torch.cuda.is_available():
        local_rank = os.environ.get("LOCAL_RANK")
        if local_rank is not None or task is None or "CUDA_VISIBLE_DEVICES" in os.environ:
            index = int(local_rank or 0)
        else:
            index = task % torch.cuda.device_count()
        backbone.to(f"cuda:{index}")
    return backbone


def cache_features(dataset_paths, cache_dir: str | Path, backbone=None, batch_size: int = 32,
                   shard_rows: int = DEFAULT_SHARD_ROWS, progress: bool = True, token_dtype: str | None = None,
                   rebuild: bool = False) -> Path:
    """Compute `backbone`'s patch tokens for every frame of the converted datasets at `dataset_paths`
    (dataset folders or folders of them) into `cache_dir`; resumable. Returns `cache_dir`. Under torchrun /
    accelerate every rank calls it: the ranks split the shards (module docstring).

    `backbone`: a `KeplerEncoderConfig` (its backbone fields are used; None = the paper's ViT-B/16), or an
    object with `forward(images [B,3,H,W] uint8) -> [B, N_v, D_v]`, `.name`, `.image_size`,
    `.weights_hash()` such as `lerobot_kepler.model.backbone.FrozenViTBackbone`.
    `token_dtype`: one of TOKEN_DTYPES (token_shards.py); None = the existing cache's (so that training reads
    a cache of any dtype), else DEFAULT_TOKEN_DTYPE.
    `rebuild`: recompute the datasets whose frames changed since they were cached (steps.prepare_cache),
    which are refused otherwise."""
    cache_dir = Path(cache_dir)
    token_dtype = resolve_token_dtype(cache_dir, token_dtype)
    backbone = load_backbone(backbone)
    roots = dataset_roots(dataset_paths)
    shape = token_shape(backbone)
    rank, world = launch_rank()
    with process_group(world, COLLECTIVE_TIMEOUT), contextlib.ExitStack() as lock:
        complete = not rebuild and is_complete(cache_dir, roots)  # a rebuild may write: it takes the lock
        identity = None if complete else backbone_identity(backbone)  # one weights hash per process

        def prepare() -> None:
            if rank == 0:
                if not complete:  # a complete cache is only read: no lock, so any number of runs may share it
                    lock.enter_context(writer_lock(cache_dir, "feature-cache writer"))
                prepare_cache(roots, cache_dir, identity or backbone_identity(backbone), shape, shard_rows, token_dtype,
                              rebuild)

        on_all_ranks(world, prepare)
        on_all_ranks(world, lambda: cache_shards(cache_dir, roots, backbone, rank, world, batch_size, progress and rank == 0,
                                                 identity=identity))
        on_all_ranks(world, lambda: rank == 0 and finalize_cache(cache_dir, roots))
    logger.info("feature cache %s: %.0f bytes per frame", cache_dir, bytes_per_frame(cache_dir))
    return cache_dir
