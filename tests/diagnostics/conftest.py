"""A LeRobot dataset that is not a converted RH20T one (robot with a schema, one camera, no F/T), written
with LeRobot's own writer, and a tiny encoder folder with its predictor heads."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import torch

EPISODES, FRAMES, SIZE = 12, 8, 64


def _frame(q1: float, width: float) -> np.ndarray:
    """A bright square whose position follows joint 1 and whose size follows the gripper width."""
    image = np.full((SIZE, SIZE, 3), 40, np.uint8)
    x = int((q1 + 1) / 2 * (SIZE - 20))
    half = 4 + int(width * 100)
    image[20 - half // 2 : 20 + half, x : x + half] = (230, 200, 60)
    image[SIZE - 12 :, :] = (60, 90, 160)
    return image


@pytest.fixture(scope="session")
def plain_dataset(tmp_path_factory) -> Path:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path_factory.mktemp("plain") / "franka_plain"
    features = {
        "observation.images.cam": {"dtype": "video", "shape": (SIZE, SIZE, 3), "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (8,), "names": [f"q{i}" for i in range(1, 8)] + ["gripper_m"]},
    }
    ds = LeRobotDataset.create("local/franka_plain", fps=10, features=features, root=root, robot_type="franka", video_backend="pyav")
    rng = np.random.default_rng(0)
    for _ in range(EPISODES):
        start, width = rng.uniform(-1, 0.5), rng.uniform(0.0, 0.08)
        for t in range(FRAMES):
            q = np.r_[start + 0.06 * t, rng.uniform(-0.5, 0.5, 6)].astype(np.float32)
            state = np.r_[q, width].astype(np.float32)
            ds.add_frame({"observation.images.cam": _frame(float(q[0]), float(width)), "observation.state": state, "task": "t"})
        ds.save_episode()
    ds.finalize()
    return root


@pytest.fixture(scope="session")
def tiny_encoder_dir(tmp_path_factory) -> Path:
    """An untrained tiny encoder saved as kepler-train exports one (model + predictor heads + EMA target)."""
    from lerobot_kepler import KeplerEncoderConfig, KeplerEncoder
    from lerobot_kepler.model.predictors import Predictors, save_predictors

    torch.manual_seed(0)
    encoder = KeplerEncoder(KeplerEncoderConfig.tiny())
    folder = encoder.save_pretrained(tmp_path_factory.mktemp("enc") / "pretrained_model")
    predictors = Predictors(encoder.config)
    predictors.target_fuser = copy.deepcopy(encoder.fuser)  # the EMA target starts as the online fuser
    save_predictors(folder, predictors)
    return folder
