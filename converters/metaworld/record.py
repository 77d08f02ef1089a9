"""Scripted-expert demonstrations of MT1 tasks as LeRobotDataset v3, recorded through `KeplerMetaworldEnv`.

The env is the `kepler_metaworld` env plugin's (lerobot_env_kepler), the one `lerobot-eval` runs, so a
dataset holds exactly the features a policy gets in evaluation.

One dataset per task under OUT/<task>/ (robot_type "sawyer"), written by LeRobot's own writer. Seeds
S, S+1, ... are tried in turn until `episodes` successful ones are kept (at most `max_attempts`);
failed attempts are dropped but counted in the expert success rate, and every tried seed is listed
in OUT/record_report.json so the evaluation can avoid all of them.

Camera frames are stored as lossless HEVC (converters.lossless_video: x265 lossless=1, gbrp) so a
decoded frame is bit-identical to the rendered one, and the latent the `kepler_latent` step computes live at
evaluation time can be checked for equality with the dataset column (tests/closed_loop/test_study.py).

Several recordings may share OUT: each holds OUT's writer lock, and merges its tasks into splits.csv and
record_report.json (a task's rows and entry are replaced, the others kept), each written atomically after
every task. A task being recorded is marked by OUT/.recording_<task>; a rerun finds the mark left by an
interrupted (or failed) run and records that task again from its first seed, and keeps a finished task
recorded with the same settings.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from lerobot.datasets import LeRobotDataset
from tqdm import tqdm

from converters import recordings
from converters.metaworld import PROG
from converters.metaworld.splits import foreign_split, merge_splits
from converters.lossless_video import lossless_video
from lerobot_env_kepler.constants import DEFAULT_SIZE, FPS
from lerobot_env_kepler.kepler_metaworld import SCENE_NAMES, STREAM_KEYS, KeplerMetaworldEnv, canonical_task
from lerobot_kepler.data.outputs import writer_lock
from lerobot_kepler.spec import features as kf

ROBOT_TYPE = "sawyer"
ACTION_NAMES = ["dx", "dy", "dz", "gripper"]  # MetaWorld's mocap action, in [-1, 1]
SEED_COLUMN = "episode_seed"  # not an observation.* name, so no policy reads it as an input
SUCCESS_COLUMN = "next.success"
REWARD_COLUMN = "next.reward"
SETTINGS = ("episodes", "seed", "size", "max_steps", "max_attempts")  # what a kept task must have been recorded with


@dataclass
class RecordConfig:
    tasks: list[str]
    episodes: int
    seed: int
    out: Path
    size: int = DEFAULT_SIZE
    max_steps: int = 500  # MT1's max_path_length: the expert's attempt fails after this many steps
    max_attempts: int | None = None  # per task; default 3 * episodes + 10
    overwrite: bool = False
    progress: bool = True

    def __post_init__(self):
        self.tasks = list(dict.fromkeys(canonical_task(t) for t in self.tasks))  # a repeated --task is recorded once
        self.out = Path(self.out)
        if self.episodes < 1:
            raise ValueError(f"--episodes {self.episodes}: must be >= 1")
        if self.size < 16:
            raise ValueError(f"--size {self.size}: must be >= 16 pixels")
        if self.seed < 0:
            raise ValueError(f"--seed {self.seed}: must be >= 0")
        if self.max_steps < 1:
            raise ValueError(f"--max-steps {self.max_steps}: must be >= 1")
        if self.max_attempts is None:
            self.max_attempts = 3 * self.episodes + 10
        if self.max_attempts < self.episodes:
            raise ValueError(f"--max-attempts {self.max_attempts}: fewer seeds than --episodes {self.episodes}")

    def settings(self) -> dict:
        return {k: getattr(self, k) for k in SETTINGS}


def dataset_features(size: int) -> dict[str, dict]:
    """The data contract's features (lerobot_kepler.spec.features) with MetaWorld's 4-d action, the scene
    (object and goal positions, with its mask; kepler_metaworld.SCENE_NAMES), plus the success flag, reward
    and episode seed."""
    features = kf.converted_features(size, size)
    features[kf.ACTION] = {"dtype": "float32", "shape": (4,), "names": ACTION_NAMES}
    features[kf.SCENE_STATE] = {"dtype": "float32", "shape": (len(SCENE_NAMES),), "names": SCENE_NAMES}
    features[kf.SCENE_STATE_MASK] = {"dtype": "float32", "shape": (len(SCENE_NAMES),), "names": SCENE_NAMES}
    features[SUCCESS_COLUMN] = {"dtype": "bool", "shape": (1,), "names": None}
    features[REWARD_COLUMN] = {"dtype": "float32", "shape": (1,), "names": None}
    features[SEED_COLUMN] = {"dtype": "int64", "shape": (1,), "names": None}
    return features


def expert_episode(env: KeplerMetaworldEnv, seed: int, max_steps: int) -> tuple[list[dict], bool]:
    """One expert rollout from reset(seed): the frames (observation, the action taken in it, the success
    and reward that action led to) and whether it succeeded within max_steps."""
    obs, _ = env.reset(seed=seed)
    raw = env.last_raw_obs
    frames, success = [], False
    for _ in range(max_steps):
        action = np.clip(env.expert_policy.get_action(raw), -1.0, 1.0).astype(np.float32)
        next_obs, reward, terminated, truncated, info = env.step(action)
        success = bool(info["is_success"])
        frames.append(_frame(obs, action, success, reward, seed, env.task_description))
        if terminated or truncated:
            break
        obs, raw = next_obs, env.last_raw_obs
    return frames, success


def _frame(obs: dict, action, success: bool, reward: float, seed: int, task: str) -> dict:
    frame = {kf.IMAGE: obs["pixels"]["primary"], kf.STATE: obs["agent_pos"]}
    frame.update({feature: obs[key] for key, feature in STREAM_KEYS.items()})
    frame.update({kf.ACTION: action, SUCCESS_COLUMN: np.array([success]), REWARD_COLUMN: np.array([reward], np.float32),
                  SEED_COLUMN: np.array([seed], np.int64), "task": task})
    return frame


def record_task(cfg: RecordConfig, task: str) -> dict:
    """Write OUT/<task>/ (replacing what `plan` cleared for it) and return the task's report entry."""
    root = cfg.out / task
    recordings.mark(cfg.out, task).touch()
    shutil.rmtree(root, ignore_errors=True)
    dataset = LeRobotDataset.create(f"local/metaworld_{task}", fps=FPS, features=dataset_features(cfg.size), root=root,
                                    robot_type=ROBOT_TYPE, use_videos=True, rgb_encoder=lossless_video(),
                                    video_backend="pyav")
    env = KeplerMetaworldEnv(task, size=cfg.size, max_episode_steps=cfg.max_steps, fps=FPS)
    kept, tried, steps = [], [], []
    bar = tqdm(total=cfg.episodes, desc=f"expert demos {task}", disable=not cfg.progress)
    try:
        for seed in range(cfg.seed, cfg.seed + cfg.max_attempts):
            frames, success = expert_episode(env, seed, cfg.max_steps)
            tried.append({"seed": seed, "success": success, "steps": len(frames)})
            if not success:
                continue
            for frame in frames:
                dataset.add_frame(frame)
            dataset.save_episode()
            kept.append(seed)
            steps.append(len(frames))
            bar.update(1)
            if len(kept) == cfg.episodes:
                break
    finally:
        bar.close()
        env.close()
        dataset.finalize()
    if len(kept) < cfg.episodes:
        shutil.rmtree(root)  # too few demonstrations: nothing of this task is kept
        recordings.mark(cfg.out, task).unlink()
        raise RuntimeError(f"--task {task}: the expert succeeded on only {len(kept)} of {len(tried)} seeds "
                           f"from {cfg.seed}; need --episodes {cfg.episodes} (raise --max-steps or lower --episodes)")
    n_success = sum(t["success"] for t in tried)
    return {"task": task, "root": str(root), "config": cfg.settings(), "episodes": len(kept), "kept_seeds": kept, "tried": tried,
            "expert_success_rate": n_success / len(tried), "expert_successes": n_success, "expert_attempts": len(tried),
            "frames": int(sum(steps)), "mean_steps": float(np.mean(steps))}


def read_report(out: Path) -> dict:
    """OUT/record_report.json, or an empty one; a damaged file is named."""
    return recordings.read_report(out, "tasks", _header())


def plan(cfg: RecordConfig, report: dict) -> list[str]:
    """The tasks to record (converters.recordings.plan): those without a dataset, one left unfinished, and with
    --overwrite every one; a finished task recorded with other settings, or by an older recorder without a
    column this one writes, is refused before any work."""
    todo = recordings.plan(cfg.out, cfg.tasks, {t["task"]: t for t in report["tasks"]}, cfg.settings(), cfg.overwrite)
    for task in cfg.tasks:
        if task not in todo and (missing := _missing_features(cfg.out / task, cfg.size)):
            raise FileExistsError(f"{cfg.out / task}: recorded without {', '.join(missing)} (an older recorder); "
                                  "pass --overwrite to replace it")
    return todo


def _missing_features(root: Path, size: int) -> list[str]:
    """The features this recorder writes that the dataset at `root` lacks (its meta/info.json): a dataset
    recorded before the scene and the wrist F/T existed would otherwise be kept beside new ones."""
    info = root / "meta" / "info.json"
    if not info.is_file():
        return []
    try:
        have = json.loads(info.read_text())["features"]
    except (ValueError, KeyError) as err:
        raise ValueError(f"{info}: unreadable dataset info ({err}); pass --overwrite to record it afresh") from None
    return sorted(set(dataset_features(size)) - set(have))


def merge_report(out: Path, entry: dict, splits) -> dict:
    """Replace `entry`'s task in OUT/record_report.json, keep the others; atomic (temp file + rename)."""
    return recordings.merge_report(out, "tasks", "task", entry, _header(), splits)


def _header() -> dict:
    return {"fps": FPS, "robot_type": ROBOT_TYPE}


def record(cfg: RecordConfig) -> dict:
    """Record every task of `cfg` into cfg.out (see the module docstring); returns the merged report."""
    with writer_lock(cfg.out, PROG):
        if why := foreign_split(cfg.out):
            raise ValueError(why)
        report = read_report(cfg.out)
        for task in plan(cfg, report):
            entry = record_task(cfg, task)
            report = merge_report(cfg.out, entry, merge_splits(cfg.out, task, entry["kept_seeds"]))
            recordings.mark(cfg.out, task).unlink()
    return report
