"""Shared fixtures: a small synthetic RH20T corpus and its conversion, and 2-process launches.

- `run_two_ranks`: runs a script in 2 CPU processes (torch.distributed, gloo).

- `rh20t_root`: kepler_fixtures.rh20t_synth corpus (seed 0, every config, 3 robot scenes + 1 `_human`
  scene per config, 32 frames, 128x96, the default trap spread) under a session tmp folder; its
  `synth_manifest.json` lists every scene's traps and ground-truth counts.
- `converted_root`: that corpus converted with `converters.rh20t.convert` (workers=1, fast
  encoder): `rh20t_cfg1` .. `rh20t_cfg7` (LeRobotDataset v3, repo ids `local/rh20t_cfgN`),
  `splits.csv`, `conversion_report.json`.
- `readable_root`: a demo-style converted corpus (seed 0, one robot, 2 configurations x 10 (cfg, task, user)
  groups, no traps) whose held-out groups raw pixels can read; the session corpus has one held-out group
  per config and no feature reads it.
- `tiny_cache`: the feature cache (tiny random ViT) of every converted configuration, the one a tiny
  `kepler-train` run on `converted_root` fills for itself; training, monitor and matching runs share it.
- `single_process_cache`: the one-process feature cache (tiny ViT) of SHARDED in shards of SHARD_ROWS,
  which every split run (torchrun ranks, datatrove tasks) must equal; `same_cache(a, b)` checks it.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

RH20T_SEED = 0
RH20T_SCENES_PER_CONFIG = 3
RH20T_FRAMES = 32
RH20T_IMAGE_SIZE = (128, 96)


@pytest.fixture(scope="session")
def rh20t_root(tmp_path_factory) -> Path:
    from kepler_fixtures.rh20t_synth import generate_corpus

    root = tmp_path_factory.mktemp("rh20t_src")
    generate_corpus(
        root, RH20T_SEED, scenes_per_config=RH20T_SCENES_PER_CONFIG, frames_per_scene=RH20T_FRAMES,
        traps="default", image_size=RH20T_IMAGE_SIZE, progress=False,
    )
    return root


@pytest.fixture(scope="session")
def converted_root(rh20t_root, tmp_path_factory) -> Path:
    from converters.rh20t.convert import convert

    out = tmp_path_factory.mktemp("rh20t_converted")
    convert(rh20t_root, out, workers=1)
    return out


@pytest.fixture(scope="session")
def readable_root(tmp_path_factory) -> Path:
    from converters.rh20t.convert import convert
    from kepler_fixtures.rh20t_synth import generate_corpus

    root = tmp_path_factory.mktemp("readable")
    generate_corpus(root / "src", 0, configs=(3, 4), scenes_per_config=10, frames_per_scene=32, traps="none",
                    human_per_config=0, progress=False, fixed_cameras=1)
    convert(root / "src", root / "lerobot", workers=1)
    return root / "lerobot"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def free_port() -> int:
    """A free local TCP port for a launch's rendezvous."""
    return _free_port()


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


@pytest.fixture(scope="session")
def tiny_cache(converted_root, tmp_path_factory) -> Path:
    """Feature cache of all seven converted configurations, made by the tiny random ViT."""
    from lerobot_kepler.model.backbone import FrozenViTBackbone
    from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
    from lerobot_kepler.training.cache import cache_features

    return cache_features([converted_root], tmp_path_factory.mktemp("cache"), FrozenViTBackbone(KeplerEncoderConfig.tiny()), progress=False)


SHARDED = ("rh20t_cfg3", "rh20t_cfg6")  # 85 + 53 rows: 6 + 4 shards of SHARD_ROWS, several per video file
SHARD_ROWS = 16
SHARD_BATCH = 8


@pytest.fixture(scope="session")
def single_process_cache(converted_root, tmp_path_factory) -> Path:
    """The one-process cache of SHARDED in shards of SHARD_ROWS: what every split run must equal."""
    from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
    from lerobot_kepler.training.cache import cache_features

    return cache_features([converted_root / n for n in SHARDED], tmp_path_factory.mktemp("single_cache"),
                          KeplerEncoderConfig.tiny(), batch_size=SHARD_BATCH, shard_rows=SHARD_ROWS, progress=False)


def _cache_files(cache: Path) -> list[str]:
    return sorted(str(p.relative_to(cache)) for p in cache.rglob("*") if p.is_file())


@pytest.fixture(scope="session")
def same_cache():
    """same_cache(a, b): the manifests, token shards and done flags equal byte for byte, rows.npz array for
    array (np.savez stamps its zip entries with the time of writing)."""
    import numpy as np

    def check(cache: Path, expected: Path) -> None:
        assert _cache_files(cache) == _cache_files(expected)
        for name in _cache_files(expected):
            if name.endswith(".npz"):
                with np.load(cache / name) as got, np.load(expected / name) as want:
                    assert got.files == want.files
                    for k in want.files:
                        assert np.array_equal(got[k], want[k]), (name, k)
            else:
                assert (cache / name).read_bytes() == (expected / name).read_bytes(), name

    return check
