"""datatrove executors for shard tasks: one place that turns `--executor local|slurm|ray --tasks N --cluster JSON`
into a LocalPipelineExecutor, SlurmPipelineExecutor or RayPipelineExecutor (the RH20T converter's pipeline
and the feature cache's both run through it).

`--cluster` holds the executor's settings, CLUSTER_KEYS: Slurm's partition (required there), time,
cpus_per_task, mem_per_cpu_gb, gpus_per_task, qos; Ray's cpus_per_task, mem_per_cpu_gb, gpus_per_task and
address (a running cluster's, e.g. "auto" on one of its nodes; without it `ray.init()` starts a local one).
"""

from __future__ import annotations

import os
import random
import time
from pathlib import Path

from datatrove.executor import ray as ray_executor
from datatrove.utils.stats import PipelineStats

EXECUTORS = ("local", "slurm", "ray")
CLUSTER_KEYS = {
    "local": set(),
    "slurm": {"partition", "time", "cpus_per_task", "mem_per_cpu_gb", "gpus_per_task", "qos"},
    "ray": {"address", "cpus_per_task", "mem_per_cpu_gb", "gpus_per_task"},
}


def check_cluster(kind: str, cluster: dict) -> dict:
    """ValueError naming --cluster for a setting `kind` does not take, or Slurm without a partition."""
    if kind not in EXECUTORS:
        raise ValueError(f"unknown executor {kind!r}; choose local, slurm or ray")
    unknown = sorted(set(cluster) - CLUSTER_KEYS[kind])
    if unknown:
        raise ValueError(f"--cluster: {unknown} are no settings of the {kind} executor (it takes {sorted(CLUSTER_KEYS[kind])})")
    if kind == "slurm" and not cluster.get("partition"):
        raise ValueError('--cluster: the slurm executor needs a partition, e.g. --cluster \'{"partition": "gpu"}\'')
    return cluster


def check_executor_args(parser, executor: str | None, tasks: int | None, cluster: dict | None) -> None:
    """argparse's one-line error for `--tasks` / `--cluster` without `--executor`, or a bad `--cluster`
    (the converter's and kepler-cache's CLIs share these flags)."""
    if executor is None and (tasks or cluster):
        parser.error("--tasks and --cluster go with --executor local|slurm|ray")
    if executor is not None:
        try:
            check_cluster(executor, cluster or {})
        except ValueError as err:
            parser.error(str(err))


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


def make_executor(kind: str, pipeline: list, tasks: int, workers: int, logging_dir: Path, depends=None, **cluster):
    """A datatrove executor of `kind` ("local", "slurm", "ray") running `pipeline` over `tasks` ranks."""
    check_cluster(kind, cluster)
    # skip_completed=False: the shard markers decide what is done (datatrove logs can outlive the output)
    common = {"pipeline": pipeline, "tasks": tasks, "logging_dir": str(logging_dir), "depends": depends,
              "skip_completed": False}
    if kind == "local":
        from datatrove.executor import LocalPipelineExecutor

        return LocalPipelineExecutor(workers=workers, **common)
    resources = {"cpus_per_task": cluster.get("cpus_per_task", 4), "mem_per_cpu_gb": cluster.get("mem_per_cpu_gb", 4)}
    if "gpus_per_task" in cluster:
        resources["gpus_per_task"] = cluster["gpus_per_task"]
    if kind == "slurm":
        from datatrove.executor.slurm import SlurmPipelineExecutor

        extra = {"qos": cluster["qos"]} if "qos" in cluster else {}
        return SlurmPipelineExecutor(workers=workers, job_name=Path(logging_dir).name, time=cluster.get("time", "08:00:00"),
                                     partition=cluster["partition"], **resources, **extra, **common)
    import ray

    if not ray.is_initialized():  # the caller's cluster (a test's ray.init) is used as it is
        ray.init(address=cluster.get("address"))
    return InProcessRayExecutor(workers=workers, **resources, **common)
