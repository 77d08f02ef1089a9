"""Scripted robosuite episodes as LeRobotDataset v3: one dataset per (arm, task), every Kepler stream.

OUT/<arm>_<task>/ (e.g. OUT/panda_wipe/, robot_type "robosuite_panda", fps 10) is written by LeRobot's own
writer with the data contract's features (lerobot_kepler.spec.features) plus `tool_contact` and
`episode_seed`; frames are lossless HEVC (converters.lossless_video). Seeds S .. S+N-1 are recorded in
every dataset: seed s is the same scene for every arm (converters.robosuite.splits). Every episode is kept,
whether the script succeeded or not (its F/T is contact physics either way); OUT/record_report.json lists each
one's seed, success (robosuite's own criterion) and score, and per dataset the recording speed and the F/T
norm at contact and in free motion.

Recordings into one OUT merge under its writer lock (lerobot_kepler.data.outputs.writer_lock). A dataset is
written in checkpoints of CHECKPOINT episodes, round robin over the datasets: each is appended by LeRobot's own `LeRobotDataset.resume`,
finalized, and then the dataset's rows of splits.csv (converters.episode_splits) and entry of
record_report.json (converters.recordings) are replaced, atomically. So a rerun with a larger --episodes
(the same --seed and --size) extends each dataset by the next seeds, and an interrupted run loses at most
the checkpoint it was writing: OUT/.recording_<dataset> marks a checkpoint under way and
OUT/.backup_<dataset> holds the dataset as it was before it; a rerun puts back whichever of the two the
report describes (`recover`). --minutes M starts no checkpoint after M minutes: the run ends with every
dataset consistent and within CHECKPOINT episodes of the others, and a rerun extends them. Other --seed or
--size, or fewer --episodes than recorded, are refused before any work unless --overwrite.
"""

from __future__ import annotations

import difflib
import json
import logging
import os
import platform
import shutil
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from tqdm import tqdm

from converters import episode_splits, recordings
from converters.robosuite import PROG
from lerobot_env_kepler.robosuite_sim import CONTROL_HZ, FPS, ROBOT_TYPE, ROBOTS, TASKS, Camera
from converters.robosuite.splits import COLUMNS, splits_table
from lerobot_kepler.data.outputs import writer_lock
from lerobot_kepler.spec import features as kf

logger = logging.getLogger(__name__)

HEADER = {"fps": FPS, "control_hz": CONTROL_HZ}  # the report's fields before its datasets
SETTINGS = ("seed", "size")  # what a dataset must have been recorded with to be kept or extended
CHECKPOINT = 2  # episodes per append: what an interruption can lose of a dataset, and the round robin's step
INSTALL = "pip install 'lerobot-kepler[robosuite]' && pip install --no-deps robosuite==1.5.2"


def _choose(flag: str, value: str, known: tuple[str, ...]) -> str:
    """`value` as spelled in `known` (case-insensitive), or one clear error offering the closest names."""
    match = {k.lower(): k for k in known}.get(value.lower())
    if match is None:
        close = difflib.get_close_matches(value, known, n=2, cutoff=0.5)
        hint = f" (did you mean {' or '.join(close)}?)" if close else ""
        raise ValueError(f"{flag} {value!r}: not one of {', '.join(known)}{hint}")
    return match


@dataclass
class RecordConfig:
    robots: list[str]
    tasks: list[str]
    episodes: int
    seed: int
    out: Path
    size: int = 96
    overwrite: bool = False
    progress: bool = True
    minutes: float | None = None  # no checkpoint is started after this many minutes (None: no limit)

    def __post_init__(self):
        self.robots = list(dict.fromkeys(_choose("--robot", r, ROBOTS) for r in self.robots))
        self.tasks = list(dict.fromkeys(_choose("--task", t, TASKS) for t in self.tasks))
        self.out = Path(self.out)
        if self.episodes < 1:
            raise ValueError(f"--episodes {self.episodes}: must be >= 1")
        if self.seed < 0:
            raise ValueError(f"--seed {self.seed}: must be >= 0")
        if self.size < 16:
            raise ValueError(f"--size {self.size}: must be >= 16 pixels")
        if self.minutes is not None and not self.minutes > 0:
            raise ValueError(f"--minutes {self.minutes}: must be > 0")

    def settings(self) -> dict:
        return {k: getattr(self, k) for k in SETTINGS}

    def datasets(self) -> list[tuple[str, str, str]]:
        """(dataset name, arm, task), arm-major."""
        return [(dataset_name(r, t), r, t) for r in self.robots for t in self.tasks]


def dataset_name(robot: str, task: str) -> str:
    return f"{robot.lower()}_{task.lower()}"


def check_installed() -> None:
    """One clear error when robosuite is missing (before any work)."""
    import importlib.util

    if importlib.util.find_spec("robosuite") is None:
        raise ValueError(f"robosuite is not installed; {INSTALL}")


def dataset_features(size: int) -> dict[str, dict]:
    from converters.robosuite.episode import EXTRA_FEATURES

    return {**kf.converted_features(size, size), **EXTRA_FEATURES}


def ft_at_contact(frames: list[dict]) -> dict:
    """|F| (N) of the frames' zeroed F/T with the tool in contact and in free motion: what the README quotes."""
    from converters.robosuite.episode import CONTACT_COLUMN

    norm = np.array([np.linalg.norm(f[kf.FORCE_TORQUE][:3]) for f in frames])
    contact = np.array([bool(np.ravel(f[CONTACT_COLUMN])[0]) for f in frames])

    def stats(x):
        return {"frames": int(len(x)), "median_N": float(np.median(x)) if len(x) else None,
                "p95_N": float(np.percentile(x, 95)) if len(x) else None, "max_N": float(x.max()) if len(x) else None}

    return {"contact": stats(norm[contact]), "free": stats(norm[~contact])}


def backup(out: Path, name: str) -> Path:
    return Path(out) / f".backup_{name}"


def episodes_on_disk(root: Path) -> int | None:
    """The episode count a dataset's meta/info.json states, or None without a readable one."""
    try:
        return int(json.loads((Path(root) / "meta" / "info.json").read_text())["total_episodes"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def ft_on_disk(root: Path) -> dict:
    """`ft_at_contact` of every frame a dataset holds (read from its parquet files, so it covers every append)."""
    import pandas as pd

    from converters.robosuite.episode import CONTACT_COLUMN

    files = sorted((Path(root) / "data").glob("*/*.parquet"))
    table = pd.concat([pd.read_parquet(f, columns=[kf.FORCE_TORQUE, CONTACT_COLUMN]) for f in files], ignore_index=True)
    return ft_at_contact([{kf.FORCE_TORQUE: np.asarray(ft), CONTACT_COLUMN: np.asarray(c)}
                          for ft, c in zip(table[kf.FORCE_TORQUE], table[CONTACT_COLUMN], strict=True)])


def recover(out: Path, name: str, entry: dict | None) -> dict | None:
    """After an interrupted checkpoint (OUT/.recording_<name> exists): put back the dataset the report's
    `entry` describes and return that entry, or remove every trace and return None (start afresh).

    Interrupted while appending, the backup holds the report's episodes: it replaces the partial dataset.
    Interrupted after the report was written (before the mark was removed), the dataset itself does."""
    root, saved = Path(out) / name, backup(out, name)
    n = len(entry["episodes"]) if entry else None
    if n is not None and saved.is_dir() and episodes_on_disk(saved) == n:
        shutil.rmtree(root, ignore_errors=True)
        saved.rename(root)
        how = f"put back its {n} recorded episodes"
    elif n is not None and root.is_dir() and episodes_on_disk(root) == n:
        shutil.rmtree(saved, ignore_errors=True)
        how = f"its {n} recorded episodes are complete"
    else:
        shutil.rmtree(root, ignore_errors=True)
        shutil.rmtree(saved, ignore_errors=True)
        entry, how = None, "recording it afresh"
    logger.warning("WARNING: %s: left unfinished by an earlier run; %s", root, how)
    recordings.mark(out, name).unlink()
    return entry


def plan(cfg: RecordConfig, entries: dict[str, dict]) -> dict[str, dict | None]:
    """{dataset: the report entry it continues from (None: record it afresh)} for every dataset that lacks
    episodes; refusals (other settings, fewer episodes than recorded, a dataset not in the report) come for
    every dataset before anything on disk changes."""
    todo = {}
    for name, _, _ in cfg.datasets():
        root, entry = cfg.out / name, entries.get(name)
        marked = recordings.mark(cfg.out, name).exists()  # interrupted: `recover` puts back the entry's dataset
        if cfg.overwrite:
            continue
        if root.exists() and entry is None and not marked:
            raise FileExistsError(f"{root}: already exists, not listed in {cfg.out / recordings.REPORT}; "
                                  "pass --overwrite to replace it")
        if entry is None or not (root.exists() or marked):
            continue  # recorded afresh
        if (old := entry.get("config") or {}) != cfg.settings():
            why = ", ".join(f"--{k} {old.get(k)} (now {v})" for k, v in cfg.settings().items() if old.get(k) != v)
            raise FileExistsError(f"{root}: already exists, recorded with {why}; pass --overwrite to replace it")
        if len(entry["episodes"]) > cfg.episodes:
            raise FileExistsError(f"{root}: already holds {len(entry['episodes'])} episodes, more than --episodes "
                                  f"{cfg.episodes}; pass a larger --episodes to extend it or --overwrite to replace it")
    for name, _, _ in cfg.datasets():
        root, entry = cfg.out / name, entries.get(name)
        if cfg.overwrite:
            shutil.rmtree(root, ignore_errors=True)
            shutil.rmtree(backup(cfg.out, name), ignore_errors=True)
            recordings.mark(cfg.out, name).unlink(missing_ok=True)
            entry = None
        elif recordings.mark(cfg.out, name).exists():
            entry = recover(cfg.out, name, entry)
        elif not root.exists():
            entry = None
        if entry is not None and len(entry["episodes"]) == cfg.episodes:
            logger.info("%s: already holds its %d episodes with these settings; kept", root, cfg.episodes)
        else:
            todo[name] = entry
    return todo


def append_episodes(cfg: RecordConfig, name: str, robot: str, task: str, entry: dict | None, seeds: list[int],
                    camera) -> dict:
    """Append the episodes of `seeds` to OUT/<name>/ (created when `entry` is None), backed up first, their
    frames rendered by `camera` (sim.Camera); return the dataset's new report entry. The caller writes the
    report, then removes the backup and the mark."""
    from lerobot.datasets import LeRobotDataset

    from converters.lossless_video import lossless_video
    from converters.robosuite.episode import run_episode
    from lerobot_kepler.spec.robots import get_robot

    root, saved = cfg.out / name, backup(cfg.out, name)
    shutil.rmtree(saved, ignore_errors=True)
    if entry is None:
        shutil.rmtree(root, ignore_errors=True)
    else:
        shutil.copytree(root, saved)  # the last consistent state, put back by `recover` if this append breaks off
    recordings.mark(cfg.out, name).touch()
    stroke = get_robot(ROBOT_TYPE[robot]).gripper_stroke_m
    if entry is None:
        dataset = LeRobotDataset.create(f"local/{name}", fps=FPS, features=dataset_features(cfg.size), root=root,
                                        robot_type=ROBOT_TYPE[robot], use_videos=True, rgb_encoder=lossless_video(),
                                        video_backend="pyav")
    else:
        dataset = LeRobotDataset.resume(f"local/{name}", root=root, rgb_encoder=lossless_video(), video_backend="pyav")
    episodes = []
    started, clock = datetime.now(UTC).isoformat(timespec="seconds"), time.perf_counter()
    try:
        for seed in tqdm(seeds, desc=name, disable=not cfg.progress):
            episode = run_episode(robot, task, seed, camera, stroke)
            for frame in episode.frames:
                dataset.add_frame(frame)
            dataset.save_episode()
            episodes.append({"seed": seed, "success": episode.success, "score": episode.score,
                             "frames": len(episode.frames), "contact_frames": episode.contact_frames})
    finally:
        dataset.finalize()
    seconds = time.perf_counter() - clock
    session = {"started_utc": started, "episodes": len(episodes), "frames": sum(e["frames"] for e in episodes),
               "seconds": seconds, "load_1min": os.getloadavg()[0]}
    sessions = [*(entry or {}).get("sessions", []), session]
    episodes = [*(entry or {}).get("episodes", []), *episodes]
    frames, seconds = sum(e["frames"] for e in episodes), sum(s["seconds"] for s in sessions)
    successes = sum(e["success"] for e in episodes)
    return {"dataset": name, "robot": robot, "robot_type": ROBOT_TYPE[robot], "task": task, "root": str(root),
            "config": cfg.settings(), "episodes": episodes, "successes": successes,
            "success_rate": successes / len(episodes), "frames": frames, "seconds": seconds,
            "frames_per_s": frames / seconds, "ft_norm": ft_on_disk(root), "sessions": sessions,
            "machine": {"cpu": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
                        "load_1min": session["load_1min"]}}


def record(cfg: RecordConfig) -> dict:
    """Record every (arm, task) of `cfg` into cfg.out (see the module docstring); returns the merged report."""
    check_installed()
    with writer_lock(cfg.out, PROG):
        if why := episode_splits.foreign_split(cfg.out, COLUMNS):
            raise ValueError(why)
        report = recordings.read_report(cfg.out, "datasets", HEADER)
        which = {name: (robot, task) for name, robot, task in cfg.datasets()}
        todo = plan(cfg, {d["dataset"]: d for d in report["datasets"]})
        cameras = {name: Camera(cfg.size) for name in todo}  # one render context per dataset (sim.py says why)
        deadline = None if cfg.minutes is None else time.monotonic() + 60 * cfg.minutes
        try:
            # Round robin, CHECKPOINT episodes of each dataset at a time: stopped early (--minutes, Ctrl-C), every
            # dataset holds about as many episodes as the others.
            while todo:
                if deadline is not None and time.monotonic() >= deadline:
                    logger.warning("WARNING: --minutes %s spent; stopped with %s short of --episodes %d; rerun to extend",
                                   cfg.minutes, ", ".join(todo), cfg.episodes)
                    break
                name = min(todo, key=lambda n: len(todo[n]["episodes"]) if todo[n] else 0)
                entry = todo[name]
                have = len(entry["episodes"]) if entry else 0
                seeds = list(range(cfg.seed + have, cfg.seed + min(have + CHECKPOINT, cfg.episodes)))
                entry = append_episodes(cfg, name, *which[name], entry, seeds, cameras[name])
                seeds = [e["seed"] for e in entry["episodes"]]
                splits = episode_splits.merge_rows(cfg.out, name, splits_table(name, *which[name], seeds))
                report = recordings.merge_report(cfg.out, "datasets", "dataset", entry, HEADER, splits)
                shutil.rmtree(backup(cfg.out, name), ignore_errors=True)
                recordings.mark(cfg.out, name).unlink()
                todo[name] = entry
                if len(entry["episodes"]) == cfg.episodes:
                    del todo[name]
                    cameras.pop(name).close()
        finally:
            for camera in cameras.values():
                camera.close()
    return report
