"""Fixtures of the kepler-encode-dataset tests: a tiny saved encoder, a non-RH20T LeRobot dataset, encoded outputs.

- `encoder_dir`: the tiny test encoder at 64 px, saved with `save_pretrained`.
- `franka_root`: a dataset written with LeRobot's writer the way any LeRobot user would: robot_type
  "franka" (schema: 7 joints, joint velocities, no F/T sensor), one camera `observation.images.wrist`,
  `observation.state` [8], `observation.joint_velocity` [7], `action` [8]; none of the converter's streams.
- `cfg1_encoded` / `cfg1_latent_only`: `rh20t_cfg1` of the session's converted corpus (tests/conftest.py)
  encoded with the defaults (z_v as observation.environment_state), with and without its video.
- `cfg1_tokens`: the same with `--tokens --patch-grid PATCH_GRID --drop-cameras`, in the same batches.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.datasets import LeRobotDataset

from lerobot_kepler import KeplerEncoderConfig, KeplerEncoder
from lerobot_kepler.encode_dataset.cli import main

FRANKA_CAMERA = "observation.images.wrist"
FPS = 10
SHARD = "rh20t_cfg1"
PATCH_GRID = 2  # of the tiny encoder's 4 x 4 patches at 64 px


@pytest.fixture(scope="session")
def encoder_dir(tmp_path_factory) -> Path:
    torch.manual_seed(0)
    return KeplerEncoder(KeplerEncoderConfig.tiny(image_size=64)).save_pretrained(tmp_path_factory.mktemp("encoder"))


@pytest.fixture(scope="session")
def encoder(encoder_dir):
    return KeplerEncoder.from_pretrained(encoder_dir)


@pytest.fixture(scope="session")
def franka_root(tmp_path_factory) -> Path:
    """2 episodes x 12 frames of 48x64 video; the frames drift so that latents differ from row to row."""
    root = tmp_path_factory.mktemp("franka") / "franka_pick"
    features = {
        FRANKA_CAMERA: {"dtype": "video", "shape": (48, 64, 3), "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (8,), "names": None},
        "observation.joint_velocity": {"dtype": "float32", "shape": (7,), "names": None},
        "action": {"dtype": "float32", "shape": (8,), "names": None},
    }
    dataset = LeRobotDataset.create("local/franka_pick", fps=FPS, features=features, root=root, robot_type="franka",
                                    use_videos=True, video_backend="pyav")
    rng = np.random.default_rng(0)
    for episode in range(2):
        base = rng.integers(0, 256, (48, 64, 3)).astype(np.int16)
        for t in range(12):
            image = np.clip(base + 12 * t - 60 * episode, 0, 255).astype(np.uint8)
            state = rng.standard_normal(8).astype(np.float32)
            dataset.add_frame({FRANKA_CAMERA: image, "observation.state": state,
                               "observation.joint_velocity": rng.standard_normal(7).astype(np.float32),
                               "action": state + 0.1, "task": f"pick {episode}"})
        dataset.save_episode()
    dataset.finalize()
    return root


def _encode(*argv) -> None:
    assert main([str(a) for a in argv]) == 0, argv


@pytest.fixture(scope="session")
def encode():
    """encode(*argv): run the CLI in-process; a non-zero exit fails the calling test."""
    return _encode


@pytest.fixture(scope="session")
def cfg1_encoded(converted_root, encoder_dir, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("encoded") / "cfg1_zv"
    _encode("--dataset", converted_root / SHARD, "--encoder", encoder_dir, "--out", out)
    return out


@pytest.fixture(scope="session")
def cfg1_latent_only(converted_root, encoder_dir, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("encoded") / "cfg1_zv_nocam"
    _encode("--dataset", converted_root / SHARD, "--encoder", encoder_dir, "--out", out, "--drop-cameras")
    return out


@pytest.fixture(scope="session")
def cfg1_tokens(converted_root, encoder_dir, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("encoded") / "cfg1_tokens"
    _encode("--dataset", converted_root / SHARD, "--encoder", encoder_dir, "--out", out, "--tokens",
            "--patch-grid", PATCH_GRID, "--drop-cameras")
    return out


@pytest.fixture(scope="session")
def open_dataset():
    """open_dataset(root) -> LeRobot's reader on a local dataset (PyAV decoding)."""
    return lambda root: LeRobotDataset(f"local/{Path(root).name}", root=root, video_backend="pyav")
