"""Cluster conversion with datatrove, as LeRobot's porting scripts do (examples/port_datasets):
one task per shard writes its own LeRobotDataset, then one task merges them with
`aggregate_datasets` and renames the result into place.

    python -m converters.rh20t.pipeline --src <RH20T> --out <dir> --shards 64 \
        [--executor local|slurm|ray] [--workers 8] [--configs 1 3] [--partition cpu] [--cluster JSON]

`--cluster` holds the executor's settings (`lerobot_kepler.data.executors`: partition, time, cpus per
task, Ray address, ...); task `rank` converts the shards `data.shards.owned_shards` gives it.

The plan (scene order, camera choice, shard boundaries) is computed once here and stored in each
configuration's partial folder, so every task agrees on it; shards are contiguous runs of scenes,
merged in rank order, which makes the result equal to the single-worker conversion. Tasks that
finished (shard json present) are skipped on a rerun. The output folder must be on a filesystem
shared by all nodes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from datatrove.pipeline.base import PipelineStep

from converters.rh20t.flags import add_configs, add_video_codec, configs_of
from lerobot_kepler.cli_args import ArgumentParser, add_cluster, add_executor, add_shards, positive_int, run_cli
from lerobot_kepler.data.executors import check_launch, make_executor
from lerobot_kepler.data.outputs import writer_lock
from lerobot_kepler.data.shards import owned_shards

# The conversion steps (av, pandas, LeRobot) are imported where they run: `--help` reads only the parser.


class ConvertShard(PipelineStep):
    """datatrove step: task `rank` writes its shards of one configuration (one each when tasks = shards)."""

    name = "RH20T shard"
    type = "Converter"

    def __init__(self, partial: str):
        super().__init__()
        self.partial = str(partial)

    def run(self, data=None, rank: int = 0, world_size: int = 1):
        from converters.rh20t.convert import load_job, run_shard

        job = load_job(Path(self.partial))
        for shard in owned_shards(len(job.shards), rank, world_size):
            result = run_shard(job, shard)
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
        from converters.rh20t.convert import finish_config, load_job

        finish_config(load_job(Path(self.partial)))
        yield from ()


def run_pipeline(src, out, tasks: int, configs=None, fps: int = 10, executor: str = "local", workers: int = -1,
                 encoder: str = "fast", logs_dir=None, overwrite: bool = False, **cluster) -> dict:
    """Convert with datatrove; returns the conversion report (as `convert`, with its refusals and its writer
    lock). A Slurm launch returns once its jobs are submitted, holding the lock only until then, and returns
    None: no report can be written before the jobs have run (rerun the command after them to write it)."""
    from converters.rh20t.convert import checked_plans, write_report

    src, out = Path(src), Path(out)
    check_launch(executor, cluster)  # before the plans and partial folders are written
    plans_by_cfg = checked_plans(src, out, configs, fps, tasks, encoder, overwrite)
    with writer_lock(out, "python -m converters.rh20t.pipeline"):
        _run_configs(plans_by_cfg, out, tasks, fps, executor, workers, encoder,
                     Path(logs_dir) if logs_dir else out / ".datatrove_logs", cluster)
        if executor == "slurm":
            return None
        return write_report(src, out, fps, encoder, list(plans_by_cfg))


def _run_configs(plans_by_cfg: dict, out: Path, tasks: int, fps: int, executor: str, workers: int, encoder: str,
                 logs_dir: Path, cluster: dict) -> None:
    from converters.rh20t.convert import prepare_config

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


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(prog="python -m converters.rh20t.pipeline", description=__doc__)
    parser.add_argument("--src", required=True, help="RH20T root (holding RH20T_cfgN/) or one RH20T_cfgN folder")
    parser.add_argument("--out", required=True, help="output folder, on a filesystem every node shares")
    add_shards(parser, "shards per configuration, one datatrove task each (required)", required=True)
    add_executor(parser, "datatrove executor the tasks run on", default="local")
    parser.add_argument("--workers", type=int, default=-1, help="tasks running at once (-1: all)")
    add_configs(parser, "configurations to convert, e.g. 1 3 (default: all found)")
    parser.add_argument("--fps", type=positive_int, default=10, help="dataset fps written to info.json")
    add_video_codec(parser)
    parser.add_argument("--logs-dir", default=None, help="datatrove's logs (default OUT/.datatrove_logs)")
    parser.add_argument("--partition", default=None, help="slurm partition")
    parser.add_argument("--cpus-per-task", type=int, default=None,
                        help="CPUs per task (default: Slurm 4; Ray min(4, the largest node's CPUs))")
    add_cluster(parser, "", help="executor settings as JSON (overrides the two above)")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.configs = configs_of(args)
    args.cluster = args.cluster or {}
    if args.executor == "slurm" and not (args.partition or args.cluster.get("partition")):
        parser.error("--executor slurm needs --partition")
    cluster = {"cpus_per_task": args.cpus_per_task} if args.executor != "local" and args.cpus_per_task else {}
    if args.partition:
        cluster["partition"] = args.partition
    cluster.update(args.cluster)
    try:
        check_launch(args.executor, cluster)
    except ValueError as err:
        parser.error(str(err))
    from converters.rh20t.video import quiet_ffmpeg

    quiet_ffmpeg()
    # an input error found once the cluster is up (a request no node can meet) is one line, as the parser's are
    return run_cli(parser.prog, lambda: run_pipeline(args.src, args.out, args.shards, configs=args.configs, fps=args.fps,
                                                     executor=args.executor, workers=args.workers, encoder=args.video_codec,
                                                     logs_dir=args.logs_dir, **cluster) and 0)


if __name__ == "__main__":
    raise SystemExit(main())
