"""`KeplerEncoder` with bad input: the image contract of `encode_images`, bad configs, local paths vs hub ids."""

from __future__ import annotations

import json
import shutil
import numpy as np
import pytest
import torch

from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
from lerobot_kepler.model.modeling_kepler import KeplerEncoder

H, W = 40, 56


@pytest.fixture(scope="module")
def encoder():
    return KeplerEncoder(KeplerEncoderConfig.tiny()).eval()


@pytest.fixture(scope="module")
def saved(encoder, tmp_path_factory):
    """A saved encoder folder (config.json, model.safetensors, README.md)."""
    return encoder.save_pretrained(tmp_path_factory.mktemp("encoder") / "pretrained_model")


@pytest.fixture(scope="module")
def frames():
    return torch.from_numpy(np.random.default_rng(0).integers(0, 256, (2, 3, H, W), dtype=np.uint8))


@pytest.mark.parametrize("pixels", ["float_0_255", "int64_0_255"])
def test_pixels_in_0_255_that_are_not_uint8_are_an_error(encoder, frames, pixels):
    images = frames.float() if pixels == "float_0_255" else frames.long()
    with pytest.raises(ValueError, match="uint8|divide by 255"):
        encoder.encode_images(images)
    # Control: the same pixels as float in [0, 1] give the uint8 latents.
    torch.testing.assert_close(encoder.encode_images(frames.float() / 255), encoder.encode_images(frames))


def test_non_finite_pixels_are_an_error(encoder, frames):
    images = frames.float() / 255
    images[1, 0, 3, 3] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        encoder.encode_images(images)


def test_a_3d_array_is_one_image_channel_first_or_last(encoder, frames):
    chw = frames[0]
    one = encoder.encode_images(chw)
    assert one.shape == (1, encoder.config.dim)
    torch.testing.assert_close(one, encoder.encode_images(frames[:1]))
    torch.testing.assert_close(one, encoder.encode_images(chw.permute(1, 2, 0)))
    assert "ONE image" in KeplerEncoder.encode_images.__doc__


def test_an_empty_batch_gives_zero_rows(encoder):
    assert encoder.encode_images(torch.zeros(0, 3, H, W, dtype=torch.uint8)).shape == (0, encoder.config.dim)
    assert encoder.encode_images(np.zeros((0, H, W, 3), np.uint8)).shape == (0, encoder.config.dim)


def test_numpy_arrays_are_accepted(encoder, frames):
    torch.testing.assert_close(encoder.encode_images(frames.numpy()), encoder.encode_images(frames))
    torch.testing.assert_close(encoder.encode_images(frames.permute(0, 2, 3, 1).numpy()), encoder.encode_images(frames))


@pytest.mark.parametrize("field, value, said", [("heads", 0, "heads=0"), ("dim", "64", "dim must be int"),
                                                 ("dim", 60, "divisible"), ("backbone_kwargs", [], "backbone_kwargs")])
def test_a_bad_config_file_is_an_error_naming_it(saved, tmp_path, tree, field, value, said):
    folder = tmp_path / "encoder"
    shutil.copytree(saved, folder)
    config = json.loads((folder / "config.json").read_text())
    config[field] = value
    (folder / "config.json").write_text(json.dumps(config))
    before = tree(folder)
    with pytest.raises(ValueError, match=said) as err:
        KeplerEncoder.from_pretrained(folder)
    assert str(folder / "config.json") in str(err.value)
    assert tree(folder) == before


@pytest.mark.parametrize("field, value", [("heads", 0), ("dim", "64"), ("num_queries", -1), ("image_size", 22.5)])
def test_a_bad_config_is_refused_when_built(field, value):
    with pytest.raises((TypeError, ValueError), match=field):
        KeplerEncoderConfig(**{field: value})


def test_a_truncated_weights_file_is_named(saved, tmp_path):
    folder = tmp_path / "encoder"
    shutil.copytree(saved, folder)
    weights = folder / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:1000])
    with pytest.raises(ValueError, match="safetensors") as err:
        KeplerEncoder.from_pretrained(folder)
    assert str(weights) in str(err.value)


@pytest.mark.parametrize("name", ["demo_out/train/pretrained_modle", "./runs/kev01", "~/no/such/encoder"])
def test_a_mistyped_path_is_not_found_naming_it(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(FileNotFoundError, match="no such encoder folder") as err:
        KeplerEncoder.from_pretrained(name)
    assert name in str(err.value)


def test_a_hub_failure_is_one_line_naming_the_repo_id(tmp_path, closed_endpoint, monkeypatch):
    from huggingface_hub import constants

    # "runs/kev01" is shaped like a hub id (owner/name), so it goes to the (unreachable) hub.
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(constants, "ENDPOINT", closed_endpoint)
    monkeypatch.setattr(constants, "HF_HUB_CACHE", str(tmp_path / "hub_cache"))
    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", False)
    with pytest.raises(OSError) as err:
        KeplerEncoder.from_pretrained("runs/kev01")
    message = str(err.value)
    assert "\n" not in message and "runs/kev01" in message and closed_endpoint in message and "check the path" in message
