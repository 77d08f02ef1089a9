"""Which shards a task owns: the one rule the feature cache, kepler-encode-dataset and the converter share.

A run's work is a list of shards (a cache's token shards over all its datasets, an encoded dataset's row
ranges, a converter's scene runs), numbered 0..n-1 in an order every process computes the same way. Task
`rank` of `world` owns shards rank, rank + world, rank + 2 world, ...: disjoint, covering, and balanced to
one shard. The tasks are the ranks of a torchrun / accelerate launch (`launch_rank`), or datatrove's
tasks (its `rank`, `world_size`), never both at once.

Ranks of a launch meet at collectives; `on_all_ranks` makes a failure on one rank an error on every rank,
so that none waits forever for a rank that has stopped.
"""

from __future__ import annotations

import contextlib
import os
from datetime import timedelta


def owned_shards(num_shards: int, rank: int, world: int) -> range:
    """The shard numbers task `rank` of `world` works on."""
    if world < 1 or not 0 <= rank < world:
        raise ValueError(f"task rank {rank} is not one of the {world} tasks")
    return range(rank, num_shards, world)


def row_ranges(num_rows: int, shard_rows: int) -> list[tuple[int, int]]:
    """[start, stop) of consecutive shards of `shard_rows` rows (the last one shorter)."""
    return [(s, min(s + shard_rows, num_rows)) for s in range(0, num_rows, shard_rows)]


def launch_rank() -> tuple[int, int]:
    """(rank, world size) of this process in a torchrun / accelerate launch; (0, 1) in a plain run.
    Read from the env:// rendezvous variables both launchers set, before any process group exists."""
    world = int(os.environ.get("WORLD_SIZE", "1") or 1)
    rank = int(os.environ.get("RANK", "0") or 0)
    if world < 1 or not 0 <= rank < world:
        raise ValueError(f"environment RANK={rank} WORLD_SIZE={world}: not a rank of the launch")
    return rank, world


@contextlib.contextmanager
def process_group(world: int, timeout: timedelta):
    """The launch's process group: an existing one (accelerate's, in the trainer), else one made here
    (gloo: it carries only the ranks' errors, never tensors) and destroyed on leaving."""
    import torch.distributed as dist  # here: the converter imports this module without torch

    own = world > 1 and not dist.is_initialized()
    if own:
        dist.init_process_group("gloo", timeout=timeout)
    try:
        yield
    finally:
        if own:
            dist.destroy_process_group()


def on_all_ranks(world: int, work):
    """work() on this rank, then a collective: every rank raises if any rank failed (a single process
    just runs it). Returns work()'s result."""
    if world == 1:
        return work()
    import torch.distributed as dist

    error, result = None, None
    try:
        result = work()
    except Exception as err:  # handed to every rank; this rank re-raises its own below
        error = err
    errors = [None] * world
    dist.all_gather_object(errors, None if error is None else f"{type(error).__name__}: {error}")
    if error is not None:
        raise error
    failed = [(r, e) for r, e in enumerate(errors) if e]
    if failed:
        raise ValueError(f"rank {failed[0][0]} of {world} failed: {failed[0][1]}")
    return result
