"""datatrove executors for shard tasks: one place that turns `--executor local|slurm|ray --tasks N --cluster JSON`
into a LocalPipelineExecutor, SlurmPipelineExecutor or RayPipelineExecutor (the RH20T converter's pipeline
and the feature cache's both run through it).

`--cluster` holds the executor's settings, CLUSTER_KEYS: Slurm's partition (required there), time,
cpus_per_task, mem_per_cpu_gb, gpus_per_task, qos; Ray's cpus_per_task, mem_per_cpu_gb, gpus_per_task and
address (a running cluster's, e.g. "auto" on one of its nodes; without it `ray.init()` starts a local one).
"""

from __future__ import annotations

from pathlib import Path

import multiprocess
from datatrove.executor.ray import RayPipelineExecutor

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


class SpawningRayExecutor(RayPipelineExecutor):
    """datatrove's Ray executor, whose tasks start their rank processes by spawn instead of fork.

    Each Ray task runs its ranks in a `multiprocess` pool made inside the Ray worker, forked by default.
    A fork copies the worker's memory but none of its gRPC threads, so a lock one of them held stays held
    in the child (Ray advises against forking its workers); in one full `make test` both forked ranks sat
    idle after their shard was written and never returned. Ray hands each task this executor by unpickling
    it in the worker before the pool is made, so that is where the default start method is switched."""

    def __setstate__(self, state: dict) -> None:
        multiprocess.set_start_method("spawn", force=True)
        self.__dict__.update(state)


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
    return SpawningRayExecutor(workers=workers, **resources, **common)
