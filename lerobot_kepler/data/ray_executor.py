"""datatrove's Ray executor with its ranks run in the actor's own process (`InProcessRayExecutor`).

Its own module so that importing the executors (every converter and cache CLI does, for `--help` too) does
not import datatrove's executors: `make_executor` imports this one for a Ray run only.
"""

from __future__ import annotations

import os
import random
import time

from datatrove.executor import ray as ray_executor
from datatrove.utils.stats import PipelineStats


class InProcessRankWorker(ray_executor.RankWorker):
    """datatrove's Ray actor, running its ranks in the actor's own process instead of a pool forked inside it.

    datatrove's actor makes a `multiprocess` pool per task. Ray advises against forking its workers (a fork
    copies a gRPC lock held by another thread: in one full `make test` both forked ranks sat idle forever after
    their shard was written), and with spawned pool processes the pool's watcher thread still spun at full CPU
    in another (load 120 on 2 cores, CI out of its 90 minutes). An actor already is a process of its own, one
    per task (tasks_per_job=1, datatrove's default), so the pool adds only that risk."""

    def run_for_rank(self, executor_ref, ranks: list[int], node_ips: list[str], node_idx: int) -> PipelineStats:
        os.environ["RAY_NODELIST"], os.environ["RAY_NODEID"] = ",".join(node_ips), str(node_idx)
        node_rank = -1 if executor_ref.nodes_per_task == 1 else node_idx
        first = 0 if executor_ref.log_first else 1  # datatrove's rank ids: 0 is the one that logs to the console
        for rank_id, rank in enumerate(ranks, start=first):
            time.sleep(random.randint(0, executor_ref.randomize_start_duration))
            executor_ref._run_for_rank(rank, rank_id, node_rank=node_rank)
        return PipelineStats()  # as datatrove's: the stats are merged from the ranks' files


class InProcessRayExecutor(ray_executor.RayPipelineExecutor):
    """datatrove's Ray executor with InProcessRankWorker as its actor. datatrove looks the actor class up as
    a global of its module when it submits a task, so it is swapped there for the length of a run only."""

    def run(self):
        default = ray_executor.RankWorker
        ray_executor.RankWorker = InProcessRankWorker
        try:
            return super().run()
        finally:
            ray_executor.RankWorker = default
