"""Helpers for the training tests: launching a script in 2 CPU processes (torch.distributed, gloo)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def run_two_ranks(tmp_path):
    """run_two_ranks(code) runs `code` in 2 fresh Python processes with RANK / WORLD_SIZE / MASTER_*
    set (the env:// rendezvous torchrun and accelerate use); `OUT` in the code is a shared folder."""

    def run(code: str, timeout: float = 120) -> Path:
        out = tmp_path / "ranks"
        out.mkdir(exist_ok=True)
        script = tmp_path / "rank_script.py"
        script.write_text(f"OUT = {str(out)!r}\n" + textwrap.dedent(code))
        port = str(_free_port())
        procs = []
        for rank in range(2):
            env = dict(os.environ, MASTER_ADDR="127.0.0.1", MASTER_PORT=port, RANK=str(rank), LOCAL_RANK=str(rank),
                       WORLD_SIZE="2", LOCAL_WORLD_SIZE="2", OMP_NUM_THREADS="1")
            procs.append(subprocess.Popen([sys.executable, str(script)], env=env, stdout=subprocess.PIPE,
                                          stderr=subprocess.STDOUT, text=True))
        logs = []
        try:
            for proc in procs:
                logs.append(proc.communicate(timeout=timeout)[0])
        finally:
            for proc in procs:
                if proc.poll() is None:
                    proc.kill()
        for proc, log in zip(procs, logs):
            assert proc.returncode == 0, log[-4000:]
        return out

    return run


TRAIN_EPOCHS = 4
TRAIN_BATCH = 64


@pytest.fixture(scope="session")
def tiny_cache(converted_root, tmp_path_factory) -> Path:
    """Feature cache of all seven converted configurations, made by the tiny random ViT."""
    from lerobot_kepler.backbone import FrozenViTBackbone
    from lerobot_kepler.configuration_kepler import KeplerConfig
    from lerobot_kepler.training.cache import cache_features

    return cache_features([converted_root], tmp_path_factory.mktemp("cache"), FrozenViTBackbone(KeplerConfig.tiny()), progress=False)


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
