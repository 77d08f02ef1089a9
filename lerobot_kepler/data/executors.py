"""datatrove executors for shard tasks: one place that turns `--executor local|slurm|ray --shards N --cluster JSON`
into a LocalPipelineExecutor, SlurmPipelineExecutor or RayPipelineExecutor (the RH20T converter's pipeline
and the feature cache's both run through it).

`--cluster` holds the executor's settings, CLUSTER_KEYS: Slurm's partition (required there), time,
cpus_per_task, mem_per_cpu_gb, gpus_per_task, qos; Ray's cpus_per_task, mem_per_cpu_gb, gpus_per_task and
address (a running cluster's, e.g. "auto" on one of its nodes; without it `ray.init()` starts a local one).
Values are type-checked before anything starts (CLUSTER_TYPES; Slurm's time also against the formats sbatch
reads, SLURM_TIME), and a Slurm launch needs `sbatch` on PATH (`check_submitter`): both are refused in one line
before a launcher writes anything (a manifest, a partial folder, datatrove's logs).

Ray's per-task request defaults to what the cluster's largest node has (at most 4 CPUs, at most 4 GiB per CPU),
so `--executor ray` with no `--cluster` runs on a laptop's local cluster; a request that no node can meet is
refused at once, naming the request and the nodes (Ray itself would wait for such a node forever).
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

from numbers import Real

from lerobot_kepler.cli_args import EXECUTORS  # defined with the CLI flags that name them

CLUSTER_KEYS = {
    "local": set(),
    "slurm": {"partition", "time", "cpus_per_task", "mem_per_cpu_gb", "gpus_per_task", "qos"},
    "ray": {"address", "cpus_per_task", "mem_per_cpu_gb", "gpus_per_task"},
}

# Each setting's type, and the least value of a count or an amount.
CLUSTER_TYPES = {"partition": (str, None), "time": (str, None), "qos": (str, None), "address": (str, None),
                 "cpus_per_task": (int, 1), "gpus_per_task": (int, 0), "mem_per_cpu_gb": (Real, 0.25)}
TYPE_NAMES = {str: "a string", int: "an integer", Real: "a number"}
DEFAULT_CPUS_PER_TASK, DEFAULT_MEM_PER_CPU_GB = 4, 4  # datatrove's Slurm defaults; Ray's are capped by the nodes
# sbatch --time: minutes, minutes:seconds, hours:minutes:seconds, days-hours, days-hours:minutes, days-hours:minutes:seconds
SLURM_TIME = re.compile(r"\d+(:\d{1,2}){0,2}|\d+-\d{1,2}(:\d{1,2}){0,2}|UNLIMITED|INFINITE")


def _check_value(key: str, value) -> None:
    kind, least = CLUSTER_TYPES[key]
    if isinstance(value, bool) or not isinstance(value, kind):
        raise ValueError(f"--cluster: {key} must be {TYPE_NAMES[kind]}, got {value!r}")
    if least is not None and value < least:
        raise ValueError(f"--cluster: {key} must be >= {least}, got {value!r}")


def check_cluster(kind: str, cluster: dict) -> dict:
    """ValueError naming --cluster for a setting `kind` does not take, a value of the wrong type or range, or
    Slurm without a partition."""
    if kind not in EXECUTORS:
        raise ValueError(f"unknown executor {kind!r}; choose local, slurm or ray")
    unknown = sorted(set(cluster) - CLUSTER_KEYS[kind])
    if unknown:
        raise ValueError(f"--cluster: {unknown} are no settings of the {kind} executor (it takes {sorted(CLUSTER_KEYS[kind])})")
    for key, value in cluster.items():
        _check_value(key, value)
    if kind == "slurm" and "time" in cluster and not SLURM_TIME.fullmatch(cluster["time"]):
        raise ValueError(f"--cluster: time must be a Slurm time limit such as \"08:00:00\", \"90\" (minutes) or \"1-12:00:00\", got {cluster['time']!r}")
    if kind == "slurm" and not cluster.get("partition"):
        raise ValueError('--cluster: the slurm executor needs a partition, e.g. --cluster \'{"partition": "gpu"}\'')
    return cluster


def check_submitter(kind: str) -> None:
    """ValueError, one line, when `kind` submits through a command this machine lacks: Slurm's `sbatch`
    (datatrove would fail on it only after the launcher had written its plan and its logs)."""
    if kind == "slurm" and shutil.which("sbatch") is None:
        raise ValueError("--executor slurm: sbatch (Slurm's job submission command) is not on PATH here; "
                         "launch from a Slurm login node, or use --executor local or ray")


def check_launch(kind: str, cluster: dict) -> dict:
    """`check_cluster` and `check_submitter`: what a launcher calls before it writes anything."""
    check_cluster(kind, cluster)
    check_submitter(kind)
    return cluster


def check_executor_args(parser, executor: str | None, tasks: int | None, cluster: dict | None) -> None:
    """argparse's one-line error for `--shards` / `--cluster` without `--executor`, a bad `--cluster`, or a
    Slurm launch without sbatch (the converter's and kepler-cache's CLIs share these flags)."""
    if executor is None and (tasks or cluster):
        parser.error("--shards and --cluster go with --executor local|slurm|ray")
    if executor is not None:
        try:
            check_launch(executor, cluster or {})
        except ValueError as err:
            parser.error(str(err))


def make_executor(kind: str, pipeline: list, tasks: int, workers: int, logging_dir: Path, depends=None, **cluster):
    """A datatrove executor of `kind` ("local", "slurm", "ray") running `pipeline` over `tasks` ranks."""
    check_cluster(kind, cluster)
    # skip_completed=False: the shard markers decide what is done (datatrove logs can outlive the output)
    common = {"pipeline": pipeline, "tasks": tasks, "logging_dir": str(logging_dir), "depends": depends,
              "skip_completed": False}
    if kind == "local":
        from datatrove.executor import LocalPipelineExecutor

        return LocalPipelineExecutor(workers=workers, **common)
    if kind == "slurm":
        resources = {"cpus_per_task": cluster.get("cpus_per_task", DEFAULT_CPUS_PER_TASK),
                     "mem_per_cpu_gb": cluster.get("mem_per_cpu_gb", DEFAULT_MEM_PER_CPU_GB)}
        if "gpus_per_task" in cluster:
            resources["gpus_per_task"] = cluster["gpus_per_task"]
        from datatrove.executor.slurm import SlurmPipelineExecutor

        extra = {"qos": cluster["qos"]} if "qos" in cluster else {}
        if resources["mem_per_cpu_gb"] != int(resources["mem_per_cpu_gb"]):
            # datatrove writes --mem-per-cpu=<value>G, and sbatch reads whole numbers only: 2.5 GB is 2560M
            extra["sbatch_args"] = {"mem-per-cpu": f"{round(resources['mem_per_cpu_gb'] * 1024)}M"}
        return SlurmPipelineExecutor(workers=workers, job_name=Path(logging_dir).name, time=cluster.get("time", "08:00:00"),
                                     partition=cluster["partition"], **resources, **extra, **common)
    import ray

    started = not ray.is_initialized()  # the caller's cluster (a test's ray.init) is used as it is
    if started:
        ray.init(address=cluster.get("address"))
    try:
        resources = ray_request(cluster, [node["Resources"] for node in ray.nodes() if node.get("Alive")])
    except ValueError:
        if started:  # a refused launch leaves no cluster behind
            ray.shutdown()
        raise
    from lerobot_kepler.data.ray_executor import InProcessRayExecutor  # imports Ray's datatrove executor: only for a Ray run

    return InProcessRayExecutor(workers=workers, **resources, **common)


def ray_request(cluster: dict, nodes: list[dict]) -> dict:
    """The per-task resources of a Ray run: `cluster`'s settings, the rest sized to the largest of `nodes` (Ray's
    resource dicts: "CPU", "memory" in bytes, "GPU"). ValueError, one line, when no node can hold one task.

    Defaults: min(4, the largest node's CPUs) CPUs, and min(4 GiB, that node's memory / CPUs) per CPU."""
    biggest = max(nodes, key=lambda n: (n.get("CPU", 0), n.get("memory", 0)), default={})
    node_cpus, node_gib = int(biggest.get("CPU", 0)), biggest.get("memory", 0) / 2**30
    cpus = cluster.get("cpus_per_task", max(1, min(DEFAULT_CPUS_PER_TASK, node_cpus)))
    mem = cluster.get("mem_per_cpu_gb", min(DEFAULT_MEM_PER_CPU_GB, int(4 * node_gib / cpus) / 4))  # GiB, to 0.25
    gpus = cluster.get("gpus_per_task", 0)
    fits = [n for n in nodes if n.get("CPU", 0) >= cpus and n.get("memory", 0) >= cpus * mem * 2**30 and n.get("GPU", 0) >= gpus]
    if not fits or mem < CLUSTER_TYPES["mem_per_cpu_gb"][1]:
        have = ", ".join(f"{n.get('CPU', 0):g} CPUs / {n.get('memory', 0) / 2**30:.1f} GiB"
                         + (f" / {n['GPU']:g} GPUs" if n.get("GPU") else "") for n in nodes) or "none"
        raise ValueError(f"--cluster: a Ray task asks for {cpus} CPUs and {cpus * mem:g} GiB" + (f" and {gpus} GPUs" if gpus else "")
                         + f", which no node of the Ray cluster has (nodes: {have}); lower cpus_per_task / mem_per_cpu_gb")
    return {"cpus_per_task": cpus, "mem_per_cpu_gb": mem, **({"gpus_per_task": gpus} if "gpus_per_task" in cluster else {})}
