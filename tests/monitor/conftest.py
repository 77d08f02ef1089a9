"""A tiny encoder trained by kepler-train's `train` on the shared converted corpus (tests/conftest.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

MONITOR_EPOCHS = 8


@pytest.fixture(scope="session")
def trained_run(converted_root, tiny_cache, tmp_path_factory) -> Path:
    from lerobot_kepler.training.trainer import TrainConfig, train

    out = tmp_path_factory.mktemp("monitor_run")
    train(TrainConfig(datasets=[str(converted_root)], out=str(out), cache=str(tiny_cache), tiny=True, epochs=MONITOR_EPOCHS, batch_size=64, progress=False))
    return out
