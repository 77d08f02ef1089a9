"""Fixtures for the training tests: train configs over the shared corpus and its tiny feature cache."""

from __future__ import annotations

from pathlib import Path

import pytest


TRAIN_EPOCHS = 4
TRAIN_BATCH = 64


@pytest.fixture(scope="session")
def train_config(converted_root, tiny_cache):
    """train_config(out, **overrides) -> TrainConfig of a small run on the cached synthetic corpus."""
    from lerobot_kepler.training.trainer import TrainConfig

    def make(out, **overrides):
        base = dict(datasets=[str(converted_root)], out=str(out), cache=str(tiny_cache), tiny=True, epochs=TRAIN_EPOCHS,
                    batch_size=TRAIN_BATCH, progress=False)
        return TrainConfig(**{**base, **overrides})

    return make


@pytest.fixture(scope="session")
def reference_run(train_config, tmp_path_factory) -> Path:
    """One uninterrupted single-process training run (the baseline the resume / DDP runs must equal)."""
    from lerobot_kepler.training.trainer import train

    out = tmp_path_factory.mktemp("run_reference")
    train(train_config(out))
    return out
