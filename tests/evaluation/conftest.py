"""A tiny converted corpus for the evaluation tests, written with the real LeRobotDataset writer.

Layout mirrors the converter's output: <root>/rh20t_cfg<N>/ (LeRobot v3 dataset with
meta/rh20t_episodes.parquet) and <root>/splits.csv (cfg, task, user, split). Frames draw the
robot state into the picture (a bar whose position follows q1, a square whose size follows the
gripper), so a vision feature can recover motor state, and F/T follows q1 as contact would.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_kepler.spec import features as kf

IMAGE_SIZE = 64


def _frame_image(q1: float, gripper: float, background: np.ndarray, rng) -> np.ndarray:
    img = np.broadcast_to(background, (IMAGE_SIZE, IMAGE_SIZE, 3)).astype(np.float32).copy()
    col = int((np.sin(q1) * 0.5 + 0.5) * (IMAGE_SIZE - 8))
    img[:, col : col + 8, 0] = 250.0
    half = int(4 + gripper / 0.1 * 20)
    c = IMAGE_SIZE // 2
    img[c - half : c + half, c - half : c + half, 2] = 240.0
    img += rng.normal(0, 6, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def make_converted_dataset(root: Path, robot_type: str, cfg: int, groups: list[tuple[int, int]],
                           episodes_per_group: int = 2, frames: int = 12, seed: int = 0) -> Path:
    """Write one converted dataset; groups = [(task, user), ...], each with `episodes_per_group` scenes."""
    rng = np.random.default_rng(seed)
    ds = LeRobotDataset.create(
        repo_id=f"local/rh20t_cfg{cfg}", fps=10, features=kf.converted_features(IMAGE_SIZE, IMAGE_SIZE),
        root=root, robot_type=robot_type, use_videos=True, video_backend="pyav",
    )
    dof = 6 if robot_type == "ur5" else 7
    rows, episode = [], 0
    for task, user in groups:
        for scene in range(episodes_per_group):
            background = rng.uniform(20, 90, 3)
            phase, speed = rng.uniform(-np.pi, np.pi, 2), rng.uniform(0.2, 0.5)
            for t in range(frames):
                q = np.zeros(kf.MAX_JOINTS, np.float32)
                q[:dof] = phase[0] + speed * t + 0.3 * np.arange(dof)
                gripper = 0.1 * (np.sin(phase[1] + 0.6 * t) > 0)
                state = np.concatenate([q, [gripper]]).astype(np.float32)
                ft = np.zeros(kf.FT_DIM, np.float32) if robot_type == "franka" else (
                    np.array([5 * np.sin(q[0]), 2 * np.cos(q[0]), 10 + gripper * 50, 0.1, 0.2, 0.0], np.float32))
                tcp = np.array([0.4 + 0.1 * np.sin(q[0]), 0.1 * np.cos(q[1]), 0.3, 1, 0, 0, 0], np.float32)
                window = np.zeros((kf.EE_WINDOW_ROWS, kf.EE_SAMPLE_DIM), np.float32)
                window[:3] = np.concatenate([ft, tcp])
                mask = np.zeros(kf.EE_WINDOW_ROWS, np.float32)
                mask[:3] = 0.0 if robot_type == "franka" else 1.0
                ds.add_frame({
                    kf.IMAGE: _frame_image(q[0], gripper, background, rng),
                    kf.STATE: state,
                    kf.JOINT_VELOCITY: np.full(kf.MAX_JOINTS, speed, np.float32),
                    kf.TCP_POSE: tcp,
                    kf.FORCE_TORQUE: ft,
                    kf.EE_WINDOW: window,
                    kf.EE_WINDOW_MASK: mask,
                    kf.EE_WINDOW_DT_MS: np.zeros(kf.EE_WINDOW_ROWS, np.float32),
                    kf.SOURCE_TIMESTAMP_MS: np.array([1_600_000_000_000 + 100 * t], np.int64),
                    kf.ACTION: state,
                    "task": f"task {task}",
                })
            ds.save_episode()
            name = f"task_{task:04d}_user_{user:04d}_scene_{scene:04d}_cfg_{cfg:04d}"
            rows.append({"episode_index": episode, "scene": name, "cfg": cfg, "task": task, "user": user})
            episode += 1
    ds.finalize()
    pd.DataFrame(rows).to_parquet(root / "meta" / "rh20t_episodes.parquet")
    return root


def make_converted_root(root: Path, robots=(("ur5", 3), ("kuka", 6)), n_groups: int = 5, seed: int = 0,
                        episodes_per_group: int = 2, frames: int = 12) -> Path:
    """Several converted datasets + splits.csv: per cfg, the last two (task, user) groups are held out."""
    root.mkdir(parents=True, exist_ok=True)
    split_rows = []
    for k, (robot_type, cfg) in enumerate(robots):
        groups = [(task, 1 + task % 2) for task in range(1, n_groups + 1)]
        make_converted_dataset(root / f"rh20t_cfg{cfg}", robot_type, cfg, groups, episodes_per_group, frames, seed + k)
        for i, (task, user) in enumerate(groups):
            split_rows.append({"cfg": cfg, "task": task, "user": user, "split": "test" if i >= n_groups - 2 else "train"})
    pd.DataFrame(split_rows).to_csv(root / "splits.csv", index=False)
    return root


@pytest.fixture(scope="session")
def tiny_converted_root(tmp_path_factory) -> Path:
    return make_converted_root(tmp_path_factory.mktemp("eval_corpus") / "converted")
