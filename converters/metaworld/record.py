"""Scripted-expert demonstrations of MT1 tasks as LeRobotDataset v3, recorded through `KeplerMetaworldEnv`.

The env is the `kepler_metaworld` env plugin's (lerobot_env_kepler), the one `lerobot-eval` runs, so a
dataset holds exactly the features a policy gets in evaluation.

One dataset per task under OUT/<task>/ (robot_type "sawyer"), written by LeRobot's own writer. Seeds
S, S+1, ... are tried in turn until `episodes` successful ones are kept (at most `max_attempts`);
failed attempts are dropped but counted in the expert success rate, and every tried seed is listed
in OUT/record_report.json so the evaluation can avoid all of them.

Camera frames are stored as lossless HEVC (x265 lossless=1, gbrp: RGB planes without chroma
subsampling) so a decoded frame is bit-identical to the rendered one, and the latent the
`kepler_latent` step computes live at evaluation time can be checked for equality with the dataset
column (tests/closed_loop/test_study.py).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from lerobot.configs.video import RGBEncoderConfig
from lerobot.datasets import LeRobotDataset
from tqdm import tqdm

from converters.metaworld.splits import write_splits
from lerobot_env_kepler.constants import DEFAULT_SIZE, FPS
from lerobot_env_kepler.kepler_metaworld import STREAM_KEYS, KeplerMetaworldEnv, canonical_task
from lerobot_kepler.spec import features as kf

logger = logging.getLogger(__name__)

ROBOT_TYPE = "sawyer"
ACTION_NAMES = ["dx", "dy", "dz", "gripper"]  # MetaWorld's mocap action, in [-1, 1]
SEED_COLUMN = "episode_seed"  # not an observation.* name, so no policy reads it as an input
SUCCESS_COLUMN = "next.success"
REWARD_COLUMN = "next.reward"
REPORT = "record_report.json"


def lossless_video() -> RGBEncoderConfig:
    return RGBEncoderConfig(vcodec="hevc", pix_fmt="gbrp", crf=None, g=2,
                            extra_options={"x265-params": "lossless=1:log-level=error"})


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
        self.tasks = [canonical_task(t) for t in self.tasks]
        self.out = Path(self.out)
        if self.episodes < 1:
            raise ValueError(f"--episodes {self.episodes}: must be >= 1")
        if self.size < 16:
            raise ValueError(f"--size {self.size}: must be >= 16 pixels")
        if self.max_attempts is None:
            self.max_attempts = 3 * self.episodes + 10


def dataset_features(size: int) -> dict[str, dict]:
    """The data contract's features (lerobot_kepler.spec.features) with MetaWorld's 4-d action, plus the
    success flag, reward and episode seed."""
    features = kf.converted_features(size, size)
    features[kf.ACTION] = {"dtype": "float32", "shape": (4,), "names": ACTION_NAMES}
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
    """Write OUT/<task>/ and return the task's report entry."""
    root = cfg.out / task
    if root.exists():
        if not cfg.overwrite:
            raise FileExistsError(f"{root}: already exists (pass --overwrite to replace it)")
        shutil.rmtree(root)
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
        raise RuntimeError(f"--task {task}: the expert succeeded on only {len(kept)} of {len(tried)} seeds "
                           f"from {cfg.seed}; need --episodes {cfg.episodes} (raise --max-steps or lower --episodes)")
    n_success = sum(t["success"] for t in tried)
    return {"task": task, "root": str(root), "episodes": len(kept), "kept_seeds": kept, "tried": tried,
            "expert_success_rate": n_success / len(tried), "expert_successes": n_success, "expert_attempts": len(tried),
            "frames": int(sum(steps)), "mean_steps": float(np.mean(steps))}


def record(cfg: RecordConfig) -> dict:
    cfg.out.mkdir(parents=True, exist_ok=True)
    tasks = [record_task(cfg, task) for task in cfg.tasks]
    splits = write_splits(cfg.out, [(t["task"], t["kept_seeds"]) for t in tasks])
    report = {"config": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items()},
              "fps": FPS, "robot_type": ROBOT_TYPE, "tasks": tasks,
              "splits": splits.groupby("split").size().to_dict()}
    tmp = cfg.out / (REPORT + ".tmp")
    tmp.write_text(json.dumps(report, indent=1))
    os.replace(tmp, cfg.out / REPORT)
    return report
