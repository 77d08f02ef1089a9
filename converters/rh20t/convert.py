"""RH20T -> one LeRobotDataset v3 per configuration: the Python API behind `kepler-convert-rh20t`.

    report = convert(src, out, configs=None, fps=10, workers=1)
    summary(report)  # {cfg: {scenes, converted, episodes, frames, skipped: {reason: n}}}

Crash safety: a configuration is built in `<out>/.rh20t_cfgN.partial/` (plan, shards, merged
dataset) and renamed to `<out>/rh20t_cfgN` only once finalized, with `meta/rh20t_conversion.json`
(the input fingerprint and the scene reports) inside; so a folder named `rh20t_cfgN` is always
complete. A rerun keeps a finished dataset whose fingerprint matches, keeps the completed shards
of a partial folder whose plan matches, and discards everything else of the partial folder.

One converter writes an `out` at a time (`data.outputs.writer_lock` on `out`: its configurations share
conversion_report.json and splits.csv); a second one is refused, naming the first.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import shutil
import signal
import threading
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from converters.rh20t import PROG
from converters.rh20t.configs import parse_scene_name
from converters.rh20t.guards import CONVERSION_META, check_configs, check_options, recorded_configs, refuse_replacing
from converters.rh20t.scenes import ScenePlan, dataset_size, find_scenes, plan_scene
from converters.rh20t.dataset_shards import skipped_report, merge_shards, write_json_atomic, write_shard
from converters.rh20t.splits import write_splits
from converters.rh20t.video import quiet_ffmpeg
from lerobot_kepler.data.outputs import naming, writer_lock

CONVERTER_VERSION = 3  # 2: action from the next native tick (datasets of 1 differ); 3: image stats as LeRobot's default path


@dataclass
class ConfigJob:
    """One configuration's conversion, shared by the local workers and the datatrove tasks."""

    cfg: int
    out: Path
    fps: int
    encoder: str
    plans: list[ScenePlan]
    size: tuple[int, int] | None
    shards: list[list[ScenePlan]]  # contiguous runs of the convertible scenes, in name order
    fingerprint: str

    @property
    def final(self) -> Path:
        return self.out / f"rh20t_cfg{self.cfg}"

    @property
    def partial(self) -> Path:
        return self.out / f".rh20t_cfg{self.cfg}.partial"

    @property
    def shards_dir(self) -> Path:
        return self.partial / "shards"

    def to_dict(self) -> dict:
        return {
            "cfg": self.cfg, "out": str(self.out), "fps": self.fps, "encoder": self.encoder,
            "plans": [p.to_dict() for p in self.plans], "size": self.size,
            "shards": [[p.name for p in s] for s in self.shards], "fingerprint": self.fingerprint,
        }

    @classmethod
    def from_dict(cls, d: dict) -> ConfigJob:
        plans = [ScenePlan.from_dict(p) for p in d["plans"]]
        by_name = {p.name: p for p in plans}
        return cls(d["cfg"], Path(d["out"]), d["fps"], d["encoder"], plans,
                   tuple(d["size"]) if d["size"] else None,
                   [[by_name[n] for n in s] for s in d["shards"]], d["fingerprint"])


def _fingerprint(plans: list[ScenePlan], fps: int, encoder: str) -> str:
    """Hash of what determines a dataset: converter version, options, scene files and their sizes.
    (Not the worker count: every worker count gives the same dataset.)"""
    h = hashlib.sha256(json.dumps([CONVERTER_VERSION, fps, encoder]).encode())
    for plan in plans:
        root = Path(plan.path)
        files = sorted((str(p.relative_to(root)), p.stat().st_size) for p in root.rglob("*") if p.is_file())
        h.update(json.dumps([plan.name, files]).encode())
    return h.hexdigest()


def _contiguous(items: list, parts: int) -> list[list]:
    n = len(items)
    return [items[i * n // parts : (i + 1) * n // parts] for i in range(parts)]


def prepare_config(plans: list[ScenePlan], out: Path, cfg: int, fps: int, workers: int, encoder: str) -> ConfigJob | None:
    """Plan a configuration into its partial folder; None when a matching finished dataset exists."""
    convertible = [p for p in plans if p.skip_reason is None]
    n_shards = max(1, min(workers, len(convertible)))
    job = ConfigJob(cfg, Path(out), fps, encoder, plans, dataset_size(plans), _contiguous(convertible, n_shards),
                    _fingerprint(plans, fps, encoder))
    done = job.final / CONVERSION_META
    if done.is_file() and json.loads(done.read_text()).get("fingerprint") == job.fingerprint:
        return None
    plan_file = job.partial / "plan.json"
    previous = json.loads(plan_file.read_text()) if plan_file.is_file() else {}
    if (previous.get("fingerprint"), previous.get("shards")) != (job.fingerprint, job.to_dict()["shards"]):
        shutil.rmtree(job.partial, ignore_errors=True)  # partial output of another plan: discard
    job.shards_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(plan_file, job.to_dict())
    return job


def load_job(partial: Path) -> ConfigJob:
    return ConfigJob.from_dict(json.loads((Path(partial) / "plan.json").read_text()))


def run_shard(job: ConfigJob, rank: int) -> dict:
    with naming(job.shards_dir):  # a full disk names the configuration's partial folder
        return write_shard(job.shards[rank], job.shards_dir, rank, job.cfg, job.fps, job.size, job.encoder)


def finish_config(job: ConfigJob) -> None:
    """Merge the shards, write the conversion record, and rename the dataset into place."""
    results = [json.loads((job.shards_dir / f"shard-{r:05d}.json").read_text()) for r in range(len(job.shards))]
    merged = job.partial / "dataset"
    rows = merge_shards(job.shards_dir, results, job.cfg, merged)
    scenes = {s["scene"]: s for r in results for s in r["scenes"]}
    scenes.update({p.name: skipped_report(p, p.skip_reason, p.detail) for p in job.plans if p.skip_reason})
    record = {"fingerprint": job.fingerprint, "cfg": job.cfg, "has_dataset": bool(rows),
              "scenes": [scenes[p.name] for p in job.plans]}
    if job.final.exists():  # stale dataset of other inputs: moved aside, deleted below
        os.replace(job.final, job.partial / "stale")
    if rows:
        write_json_atomic(merged / CONVERSION_META, record)
        os.replace(merged, job.final)  # atomic: the finished dataset appears in one step
    shutil.rmtree(job.partial, ignore_errors=True)
    if not rows:  # nothing converted: keep the record (no dataset folder) for the report
        write_json_atomic(job.out / f".rh20t_cfg{job.cfg}.empty.json", record)


def _record(job_or_final: Path, cfg: int) -> dict:
    done = job_or_final / f"rh20t_cfg{cfg}" / CONVERSION_META
    if done.is_file():
        return json.loads(done.read_text())
    return json.loads((job_or_final / f".rh20t_cfg{cfg}.empty.json").read_text())


def plan_all(src: Path, configs: list[int] | None) -> dict[int, list[ScenePlan]]:
    by_cfg: dict[int, list[ScenePlan]] = {}
    for path in find_scenes(src):
        try:
            plan = plan_scene(path)
        except Exception as err:  # e.g. a permission error: skip the scene, never stop the run
            ids = parse_scene_name(path.name)
            plan = ScenePlan(path.name, str(path), ids["cfg"], ids["task"], ids["user"], ids["scene"],
                             skip_reason="unexpected_error", detail=f"{path}: {type(err).__name__}: {err}")
        if configs is None or plan.cfg in configs:
            by_cfg.setdefault(plan.cfg, []).append(plan)
    return dict(sorted(by_cfg.items()))


def checked_plans(src: Path, out: Path, configs, fps: int, workers: int, encoder: str, overwrite: bool) -> dict[int, list[ScenePlan]]:
    """The refusals before any work (guards.py), then every configuration's scene plans; shared by `convert`
    and the datatrove pipeline (`workers`: its task count there)."""
    check_options(src, out, fps, workers)
    wanted = None if configs is None else [int(c) for c in configs]
    check_configs(src, wanted)
    plans_by_cfg = plan_all(src, wanted)
    refuse_replacing(out, {cfg: (_fingerprint(plans, fps, encoder), [p.name for p in plans])
                           for cfg, plans in plans_by_cfg.items()}, overwrite)
    return plans_by_cfg


def convert(src, out, configs=None, fps: int = 10, workers: int = 1, encoder: str = "fast", overwrite: bool = False) -> dict:
    """Convert an RH20T tree; writes `<out>/rh20t_cfgN`, splits.csv, conversion_report.json; returns the report.

    Refuses (before any work, see guards.py) to replace a finished dataset made from other inputs unless
    `overwrite`; the report and splits.csv keep the configurations of earlier runs into the same `out`."""
    src, out = Path(src), Path(out)
    plans_by_cfg = checked_plans(src, out, configs, fps, workers, encoder, overwrite)
    with writer_lock(out, PROG):
        for cfg in plans_by_cfg:
            (out / f".rh20t_cfg{cfg}.empty.json").unlink(missing_ok=True)
        jobs = [job for cfg, plans in plans_by_cfg.items() if (job := prepare_config(plans, out, cfg, fps, workers, encoder))]
        tasks = [(job, rank) for job in jobs for rank in range(len(job.shards))]
        if workers > 1 and len(tasks) > 1:
            _run_pool(tasks, workers)
        else:
            for job, rank in tasks:
                run_shard(job, rank)
        for job in jobs:
            with naming(job.partial):
                finish_config(job)
        return write_report(src, out, fps, encoder, sorted(set(plans_by_cfg) | set(recorded_configs(out))))


def _worker_init() -> None:
    # Ctrl-C reaches the whole process group: only the parent handles it (and stops the workers), so the
    # user sees one line instead of a traceback per worker, and no pool is left waiting for dead workers.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # tqdm's default lock is a multiprocessing semaphore; a worker terminated mid-bar would leave it to the
    # resource tracker, which then warns of a leak after the one-line message. A worker's bars need no more
    # than a thread lock.
    from tqdm import tqdm

    tqdm.set_lock(threading.RLock())
    quiet_ffmpeg()


def _run_pool(tasks: list[tuple[ConfigJob, int]], workers: int) -> None:
    """Every configuration's shards in one pool; spawn: no inherited threads or open encoders. Interrupted,
    the workers are terminated: a shard cut short is redone by the rerun, finished ones are kept."""
    pool = multiprocessing.get_context("spawn").Pool(workers, initializer=_worker_init)
    try:
        pool.starmap(run_shard, tasks)
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()
        del pool  # frees its queues' semaphores now, not at exit (where the resource tracker would warn of a leak)


def write_report(src: Path, out: Path, fps: int, encoder: str, cfgs: list[int]) -> dict:
    """conversion_report.json and splits.csv from the per-configuration records."""
    records = {cfg: _record(out, cfg) for cfg in cfgs}
    scenes = [s for cfg in cfgs for s in records[cfg]["scenes"]]
    report = {
        "src": str(src), "fps": fps, "encoder": encoder,
        "datasets": {str(cfg): (f"rh20t_cfg{cfg}" if rec["has_dataset"] else None) for cfg, rec in records.items()},
        "scenes": scenes,
    }
    report["summary"] = {str(k): v for k, v in summary(report).items()}
    write_splits(out)
    tmp = out / "conversion_report.json.tmp"
    tmp.write_text(json.dumps(report, indent=1))
    os.replace(tmp, out / "conversion_report.json")
    return report


def summary(report: dict) -> dict[int, dict]:
    """Per configuration: scenes, converted, episodes, frames, skipped {reason: count}."""
    out: dict[int, dict] = {}
    for s in report["scenes"]:
        row = out.setdefault(int(s["cfg"]), {"scenes": 0, "converted": 0, "episodes": 0, "frames": 0, "skipped": Counter()})
        row["scenes"] += 1
        if s["status"] == "converted":
            row["converted"] += 1
            row["episodes"] += s["episodes"]
            row["frames"] += s["frames"]
        else:
            row["skipped"][s["reason"]] += 1
    return {cfg: {**row, "skipped": dict(sorted(row["skipped"].items()))} for cfg, row in sorted(out.items())}
