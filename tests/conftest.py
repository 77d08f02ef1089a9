"""Shared session fixtures: a small synthetic RH20T corpus and its conversion.

- `rh20t_root`: converters.rh20t.synth corpus (seed 0, every config, 3 robot scenes + 1 `_human`
  scene per config, 32 frames, 128x96, the default trap spread) under a session tmp folder; its
  `synth_manifest.json` lists every scene's traps and ground-truth counts.
- `converted_root`: that corpus converted with `converters.rh20t.convert` (workers=1, fast
  encoder): `rh20t_cfg1` .. `rh20t_cfg7` (LeRobotDataset v3, repo ids `local/rh20t_cfgN`),
  `splits.csv`, `conversion_report.json`.
"""

from __future__ import annotations

from pathlib import Path

import pytest

RH20T_SEED = 0
RH20T_SCENES_PER_CONFIG = 3
RH20T_FRAMES = 32
RH20T_IMAGE_SIZE = (128, 96)


@pytest.fixture(scope="session")
def rh20t_root(tmp_path_factory) -> Path:
    from converters.rh20t.synth import generate_corpus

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
