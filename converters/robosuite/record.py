"""Scripted robosuite episodes as LeRobotDataset v3: one dataset per (arm, task), every Kepler stream.

OUT/<arm>_<task>/ (e.g. OUT/panda_wipe/, robot_type "robosuite_panda", fps 10) is written by LeRobot's own
writer with the data contract's features (lerobot_kepler.spec.features) plus `tool_contact` and
`episode_seed`; frames are lossless HEVC (converters.lossless_video). Seeds S .. S+N-1 are recorded in
every dataset: seed s is the same scene for every arm (converters.robosuite.splits). Every episode is kept, whether the
script succeeded or not (its F/T is contact physics either way); OUT/record_report.json lists each one's
seed, success (robosuite's own criterion) and score, and per dataset the recording speed and the F/T norm
at contact and in free motion.

Recordings into one OUT merge under its writer lock (lerobot_kepler.data.outputs.writer_lock): each
replaces its datasets' rows of splits.csv (converters.episode_splits) and entries of record_report.json
(converters.recordings), written atomically after every dataset. OUT/.recording_<dataset> marks one being
written: a rerun records it again; a finished dataset recorded with the same settings is kept, with other
settings refused unless --overwrite.
"""

from __future__ import annotations

import difflib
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
from converters.robosuite.sim import CONTROL_HZ, FPS, ROBOT_TYPE, ROBOTS, TASKS
from converters.robosuite.splits import COLUMNS, splits_table
from lerobot_kepler.data.outputs import writer_lock
from lerobot_kepler.spec import features as kf

HEADER = {"fps": FPS, "control_hz": CONTROL_HZ}  # the report's fields before its datasets
SETTINGS = ("episodes", "seed", "size")  # what a kept dataset must have been recorded with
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
    contact = np.array([bool(f[CONTACT_COLUMN][0]) for f in frames])

    def stats(x):
        return {"frames": int(len(x)), "median_N": float(np.median(x)) if len(x) else None,
                "p95_N": float(np.percentile(x, 95)) if len(x) else None, "max_N": float(x.max()) if len(x) else None}

    return {"contact": stats(norm[contact]), "free": stats(norm[~contact])}


def record_dataset(cfg: RecordConfig, name: str, robot: str, task: str) -> dict:
    """Write OUT/<name>/ and return its report entry."""
    from lerobot.datasets import LeRobotDataset

    from converters.robosuite.episode import run_episode
    from converters.lossless_video import lossless_video
    from lerobot_kepler.spec.robots import get_robot

    root = cfg.out / name
    recordings.mark(cfg.out, name).touch()
    shutil.rmtree(root, ignore_errors=True)
    stroke = get_robot(ROBOT_TYPE[robot]).gripper_stroke_m
    dataset = LeRobotDataset.create(f"local/{name}", fps=FPS, features=dataset_features(cfg.size), root=root,
                                    robot_type=ROBOT_TYPE[robot], use_videos=True, rgb_encoder=lossless_video(),
                                    video_backend="pyav")
    episodes, frames_seen = [], []
    started, clock = datetime.now(UTC).isoformat(timespec="seconds"), time.perf_counter()
    seeds = range(cfg.seed, cfg.seed + cfg.episodes)
    try:
        for seed in tqdm(seeds, desc=name, disable=not cfg.progress):
            episode = run_episode(robot, task, seed, cfg.size, stroke)
            for frame in episode.frames:
                dataset.add_frame(frame)
            dataset.save_episode()
            frames_seen.extend({kf.FORCE_TORQUE: f[kf.FORCE_TORQUE], "tool_contact": f["tool_contact"]} for f in episode.frames)
            episodes.append({"seed": seed, "success": episode.success, "score": episode.score,
                             "frames": len(episode.frames), "contact_frames": episode.contact_frames})
    finally:
        dataset.finalize()
    seconds = time.perf_counter() - clock
    frames = sum(e["frames"] for e in episodes)
    successes = sum(e["success"] for e in episodes)
    return {"dataset": name, "robot": robot, "robot_type": ROBOT_TYPE[robot], "task": task, "root": str(root),
            "config": cfg.settings(), "episodes": episodes, "successes": successes,
            "success_rate": successes / len(episodes), "frames": frames, "started_utc": started,
            "seconds": seconds, "frames_per_s": frames / seconds, "ft_norm": ft_at_contact(frames_seen),
            "machine": {"cpu": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
                        "load_1min": os.getloadavg()[0]}}


def record(cfg: RecordConfig) -> dict:
    """Record every (arm, task) of `cfg` into cfg.out (see the module docstring); returns the merged report."""
    check_installed()
    with writer_lock(cfg.out, PROG):
        if why := episode_splits.foreign_split(cfg.out, COLUMNS):
            raise ValueError(why)
        report = recordings.read_report(cfg.out, "datasets", HEADER)
        which = {name: (robot, task) for name, robot, task in cfg.datasets()}
        entries = {d["dataset"]: d for d in report["datasets"]}
        for name in recordings.plan(cfg.out, list(which), entries, cfg.settings(), cfg.overwrite):
            entry = record_dataset(cfg, name, *which[name])
            seeds = [e["seed"] for e in entry["episodes"]]
            splits = episode_splits.merge_rows(cfg.out, name, splits_table(name, *which[name], seeds))
            report = recordings.merge_report(cfg.out, "datasets", "dataset", entry, HEADER, splits)
            recordings.mark(cfg.out, name).unlink()
    return report
