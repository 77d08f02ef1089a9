"""Fixtures of the policy-plugin tests: a saved tiny Kepler encoder, a small converted-layout dataset, and
a small dataset of precomputed Kepler tokens without a camera.

The converted-layout dataset is written with the real LeRobotDataset writer (mp4 frames, parquet, stats) using the data
contract's `converted_features`, so the plugin sees exactly the feature set a converted RH20T shard has.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from lerobot.datasets import LeRobotDataset

from lerobot_kepler import KeplerEncoderConfig, KeplerEncoder
from lerobot_kepler.spec import features as kf

DATASET_REPO_ID = "local/kepler_policy_tiny"
TOKENS_REPO_ID = "local/kepler_tokens_tiny"
FPS = 10


@pytest.fixture(scope="session")
def encoder_dir(tmp_path_factory):
    """The tiny test encoder at 64 px (16 patch tokens): the plugin does not depend on the token count,
    and the 2-core test budget does."""
    torch.manual_seed(0)
    return KeplerEncoder(KeplerEncoderConfig.tiny(image_size=64)).save_pretrained(tmp_path_factory.mktemp("encoder"))


@pytest.fixture(scope="session")
def dataset_root(tmp_path_factory):
    """2 episodes x 10 frames of 48x64 video; actions follow the state."""
    root = tmp_path_factory.mktemp("datasets") / "kepler_policy_tiny"
    features = kf.converted_features(48, 64)
    dataset = LeRobotDataset.create(DATASET_REPO_ID, fps=FPS, features=features, root=root,
                                    robot_type="flexiv", use_videos=True, video_backend="pyav")
    rng = np.random.default_rng(0)
    for _ in range(2):
        for t in range(10):
            frame = {k: rng.standard_normal(spec["shape"]).astype(np.float32) for k, spec in features.items() if spec["dtype"] == "float32"}
            frame[kf.ACTION] = frame[kf.STATE] + 0.1
            frame[kf.IMAGE] = rng.integers(0, 256, features[kf.IMAGE]["shape"], dtype=np.uint8)
            frame[kf.SOURCE_TIMESTAMP_MS] = np.array([100 * t], np.int64)
            dataset.add_frame({**frame, "task": "reach"})
        dataset.save_episode()
    dataset.finalize()
    return root


@pytest.fixture(scope="session")
def open_dataset(dataset_root):
    """open_dataset(action_steps=None) -> the dataset read back (PyAV), with `action_steps` future actions."""

    def open_(action_steps: list[int] | None = None) -> LeRobotDataset:
        deltas = {kf.ACTION: [i / FPS for i in action_steps]} if action_steps else None
        return LeRobotDataset(DATASET_REPO_ID, root=dataset_root, video_backend="pyav", delta_timestamps=deltas)

    return open_


@pytest.fixture(scope="session")
def tokens_dataset_root(encoder_dir, tmp_path_factory):
    """The layout `kepler-encode-dataset --tokens --drop-cameras` gives: observation.kepler_tokens [M, d]
    (the tiny encoder's tokens of random frames), observation.state and action; no camera. 2 x 10 frames."""
    encoder = KeplerEncoder.from_pretrained(encoder_dir)
    shape = (encoder.config.num_queries, encoder.config.dim)
    root = tmp_path_factory.mktemp("datasets") / "kepler_tokens_tiny"
    vector = {"dtype": "float32", "shape": (kf.STATE_DIM,), "names": None}
    features = {kf.STATE: vector, kf.ACTION: vector, **kf.token_features(tokens=shape)}
    dataset = LeRobotDataset.create(TOKENS_REPO_ID, fps=FPS, features=features, root=root, robot_type="flexiv", use_videos=False)
    gen = torch.Generator().manual_seed(0)
    for _ in range(2):
        with torch.no_grad():
            tokens = encoder.encode_tokens(torch.rand(10, 3, 48, 64, generator=gen))
        for t in range(10):
            state = torch.randn(kf.STATE_DIM, generator=gen)
            dataset.add_frame({kf.STATE: state.numpy(), kf.ACTION: (state + 0.1).numpy(), kf.KEPLER_TOKENS: tokens[t].numpy(), "task": "reach"})
        dataset.save_episode()
    dataset.finalize()
    return root
