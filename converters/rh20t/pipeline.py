"""Cluster conversion with datatrove, as LeRobot's porting scripts do (examples/port_datasets):
one task per shard writes its own LeRobotDataset, then one task merges them with
`aggregate_datasets` and renames the result into place.

    python -m converters.rh20t.pipeline --src <RH20T> --out <dir> --tasks 64 \
        [--executor local|slurm|ray] [--workers 8] [--configs 1,3] [--partition cpu]

The plan (scene order, camera choice, shard boundaries) is computed once here and stored in each
configuration's partial folder, so every task agrees on it; shards are contiguous runs of scenes,
merged in rank order, which makes the result equal to the single-worker conversion. Tasks that
finished (shard json present) are skipped on a rerun. The output folder must be on a filesystem
shared by all nodes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from datatrove.executor import LocalPipelineExecutor
from datatrove.pipeline.base import PipelineStep

from converters.rh20t.__main__ import parse_configs
from converters.rh20t.convert import finish_config, load_job, plan_all, prepare_config, run_shard, write_report
from converters.rh20t.video import ENCODERS, quiet_ffmpeg


class ConvertShard(PipelineStep):
    """datatrove step: task `rank` writes shard `rank` of one configuration."""

    name = "RH20T shard"
    type = "Converter"

    def __init__(self, partial: str):
        super().__init__()
        self.partial = str(partial)

    def run(self, data=None, rank: int = 0, world_size: int = 1):
        job = load_job(Path(self.partial))
        if world_size != len(job.shards):
            raise ValueError(f"{self.partial}: plan has {len(job.shards)} shards, executor runs {world_size} tasks")
        result = run_shard(job, rank)
        self.stat_update("scenes", value=len(result["scenes"]))
        self.stat_update("episodes", value=len(result["episodes"]))
        yield from ()


class MergeShards(PipelineStep):
    """datatrove step (one task): aggregate the shards and rename the dataset into place."""

    name = "RH20T merge"
    type = "Converter"

    def __init__(self, partial: str):
        super().__init__()
        self.partial = str(partial)

    def run(self, data=None, rank: int = 0, world_size: int = 1):
        finish_config(load_job(Path(self.partial)))
        yield from ()


def make_executor(kind: str, pipeline: list, tasks: int, workers: int, logging_dir: Path, depends=None, **cluster):
    """A datatrove executor of `kind` ("local", "slurm", "ray") running `pipeline` over `tasks` ranks."""
    # skip_completed=False: the shard markers decide what is done (datatrove logs can outlive the output)
    common = {"pipeline": pipeline, "tasks": tasks, "logging_dir": str(logging_dir), "depends": depends,
              "skip_completed": False}
    if kind == "local":
        return LocalPipelineExecutor(workers=workers, **common)
    if kind == "slurm":
        from datatrove.executor.slurm import SlurmPipelineExecutor

        return SlurmPipelineExecutor(workers=workers, job_name=logging_dir.name, time=cluster.get("time", "08:00:00"),
                                     partition=cluster["partition"], cpus_per_task=cluster.get("cpus_per_task", 4),
                                     mem_per_cpu_gb=cluster.get("mem_per_cpu_gb", 4), **common)
    if kind == "ray":
        from datatrove.executor.ray import RayPipelineExecutor

        return RayPipelineExecutor(workers=workers, cpus_per_task=cluster.get("cpus_per_task", 4), **common)
    raise ValueError(f"unknown executor {kind!r}; choose local, slurm or ray")


def run_pipeline(src, out, tasks: int, configs=None, fps: int = 10, executor: str = "local", workers: int = -1,
                 encoder: str = "fast", logs_dir=None, **cluster) -> dict:
    """Convert with datatrove; returns the conversion report (as `convert`)."""
    src, out = Path(src), Path(out)
    out.mkdir(parents=True, exist_ok=True)
    logs_dir = Path(logs_dir) if logs_dir else out / ".datatrove_logs"
    plans_by_cfg = plan_all(src, configs)
    for cfg, plans in plans_by_cfg.items():
        job = prepare_config(plans, out, cfg, fps, tasks, encoder)
        if job is None:
            continue
        name = f"rh20t_cfg{cfg}"
        shards = make_executor(executor, [ConvertShard(job.partial)], len(job.shards), workers,
                               logs_dir / f"{name}_{job.fingerprint[:12]}_shards", **cluster)
        merge = make_executor(executor, [MergeShards(job.partial)], 1, 1,
                              logs_dir / f"{name}_{job.fingerprint[:12]}_merge", depends=shards, **cluster)
        merge.run()
    return write_report(src, out, fps, encoder, list(plans_by_cfg))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m converters.rh20t.pipeline", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--src", required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument("--tasks", type=int, required=True, help="shards per configuration (one datatrove task each)")
    parser.add_argument("--executor", choices=("local", "slurm", "ray"), default="local")
    parser.add_argument("--workers", type=int, default=-1, help="tasks running at once (-1: all)")
    parser.add_argument("--configs", type=parse_configs, default=None)
    parser.add_argument("--fps", type=int, default=10)
    parser.add_argument("--encoder", choices=ENCODERS, default="fast")
    parser.add_argument("--logs-dir", default=None)
    parser.add_argument("--partition", default=None, help="slurm partition")
    parser.add_argument("--cpus-per-task", type=int, default=4)
    args = parser.parse_args(argv)
    if args.executor == "slurm" and not args.partition:
        parser.error("--executor slurm needs --partition")
    quiet_ffmpeg()
    cluster = {"cpus_per_task": args.cpus_per_task}
    if args.partition:
        cluster["partition"] = args.partition
    run_pipeline(args.src, args.out, args.tasks, configs=args.configs, fps=args.fps, executor=args.executor,
                 workers=args.workers, encoder=args.encoder, logs_dir=args.logs_dir, **cluster)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
