"""The encoder's config is `KeplerEncoderConfig`; `KeplerConfig`, its name before, still resolves for one
release with a warning, and checkpoints are unaffected by the rename (config.json names no class)."""

from __future__ import annotations

import json

import pytest
import torch

import lerobot_kepler
from lerobot_kepler import KeplerEncoder, KeplerEncoderConfig
from lerobot_kepler.model import configuration_kepler


def test_the_old_name_is_a_deprecated_alias_of_the_new_one():
    for module in (lerobot_kepler, configuration_kepler):
        with pytest.warns(FutureWarning, match="KeplerConfig is deprecated.*KeplerEncoderConfig"):
            assert module.KeplerConfig is KeplerEncoderConfig
    with pytest.raises(AttributeError):
        configuration_kepler.KeplerConfigs  # noqa: B018 (the attribute access is the test)


def test_a_checkpoint_written_under_either_name_loads(tmp_path):
    with pytest.warns(FutureWarning):
        old = lerobot_kepler.KeplerConfig.tiny(image_size=64)  # what a script of the previous release does
    encoder = KeplerEncoder(old).eval()
    folder = encoder.save_pretrained(tmp_path / "encoder")
    saved = json.loads((folder / "config.json").read_text())
    assert saved["model_type"] == configuration_kepler.MODEL_TYPE and not any("KeplerConfig" in str(v) for v in saved.values())
    loaded = KeplerEncoder.from_pretrained(folder)
    assert loaded.config == KeplerEncoderConfig.from_dict(saved) == old
    images = torch.rand(1, 3, 64, 64)
    torch.testing.assert_close(loaded.eval().encode_images(images), encoder.encode_images(images))
