"""Fixtures for the backbone pretrainer: a small LeJEPA run on the shared synthetic corpus."""

from __future__ import annotations

from pathlib import Path

import pytest

# Small enough for the test budget: 2 blocks of width 192 on 32 px frames in 8 px patches (16 tokens).
TEST_RUN = dict(model_kwargs={"depth": 2, "patch_size": 8}, image_size=32, proj_hidden=128, batch_size=32,
                epochs=3, max_frames=128, rankme_frames=64, progress=False)
CLI_FLAGS = ["--tiny", "--backbone-kwargs", '{"depth": 2, "patch_size": 8}', "--image-size", "32", "--proj-hidden", "128",
             "--batch-size", "32", "--epochs", "3", "--max-frames", "128", "--rankme-frames", "64", "--no-progress"]


@pytest.fixture(scope="session")
def pretrain_config(converted_root):
    """pretrain_config(out, **overrides) -> PretrainConfig of the small test run (CLI_FLAGS say the same)."""
    from lerobot_kepler.pretraining import PretrainConfig

    def make(out, **overrides):
        return PretrainConfig.tiny(**{**TEST_RUN, "datasets": [str(converted_root)], "out": str(out), **overrides})

    return make


@pytest.fixture(scope="session")
def pretrained_dir(pretrain_config, tmp_path_factory) -> Path:
    """One uninterrupted pretraining run (what the resumed run must equal)."""
    from lerobot_kepler.pretraining import pretrain_backbone

    return pretrain_backbone(pretrain_config(tmp_path_factory.mktemp("pretrained")))


@pytest.fixture(scope="session")
def random_init_dir(pretrain_config, tmp_path_factory) -> Path:
    """The same network exported untrained (epochs=0): the start of `pretrained_dir`, the control."""
    from lerobot_kepler.pretraining import pretrain_backbone

    return pretrain_backbone(pretrain_config(tmp_path_factory.mktemp("random_init"), epochs=0))
