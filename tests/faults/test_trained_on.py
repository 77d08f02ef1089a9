"""An encoder records what it was trained on (camera keys, frame sizes [H, W], robot types) in its config, so
that `kepler-encode-dataset` can tell a dataset it was not made for: before, an encoder trained on one
camera silently encoded whatever single camera a dataset had. Checkpoints without the record still load."""

from __future__ import annotations

import json
import shutil

import pytest
from huggingface_hub import ModelCard

from lerobot_kepler.model.configuration_kepler import CONFIG_NAME, KeplerEncoderConfig
from lerobot_kepler.model.modeling_kepler import KeplerEncoder

TRAIN = "lerobot_kepler.training.cli"
ENCODE = "lerobot_kepler.encode_dataset.cli"
PRIMARY = "observation.images.primary"


def _info(dataset) -> dict:
    return json.loads((dataset / "meta" / "info.json").read_text())


def _hw(info: dict, key: str) -> list[int]:
    return list(info["features"][key]["shape"][:2])  # [H, W, C] (names height, width, channels)


def test_a_config_without_the_record_loads_and_one_with_it_round_trips(tmp_path):
    plain = KeplerEncoder(KeplerEncoderConfig.tiny()).save_pretrained(tmp_path / "plain")
    saved = json.loads((plain / CONFIG_NAME).read_text())
    assert not any(k.startswith("trained_") for k in saved)  # config.json as before the fields: older readers load it
    assert KeplerEncoder.from_pretrained(plain).config.trained_camera_keys is None

    config = KeplerEncoderConfig.tiny(trained_camera_keys=[PRIMARY], trained_frame_sizes=[[96, 128]], trained_robot_types=["ur5"])
    folder = KeplerEncoder(config).save_pretrained(tmp_path / "recorded")
    assert KeplerEncoder.from_pretrained(folder).config == config
    with pytest.raises(ValueError, match=r"trained_frame_sizes must be a list of \[H, W\]"):
        KeplerEncoderConfig.tiny(trained_frame_sizes=[[96]])


def test_kepler_train_records_its_datasets_camera_frame_size_and_robot(cli, converted_copy, tmp_path):
    data = converted_copy(tmp_path)
    shutil.rmtree(data / "rh20t_cfg1")
    dataset = data / "rh20t_cfg3"
    out = tmp_path / "run"
    proc = cli(TRAIN, "--dataset", dataset, "--out", out, "--tiny", "--epochs", 1, "--batch-size", 32, "--no-progress")
    assert proc.returncode == 0, proc.stderr[-3000:]
    config = KeplerEncoder.from_pretrained(out / "pretrained_model").config
    info = _info(dataset)
    assert config.trained_camera_keys == [PRIMARY]
    assert config.trained_frame_sizes == [_hw(info, PRIMARY)]
    assert config.trained_robot_types == [info["robot_type"]]
    assert config.trained_datasets == [dataset.name]
    assert ModelCard.load(out / "pretrained_model" / "README.md").data.datasets == [dataset.name]  # the card's datasets


def _encoder(tmp_path, **trained) -> str:
    return str(KeplerEncoder(KeplerEncoderConfig.tiny(image_size=64, **trained)).save_pretrained(tmp_path / "encoder"))


def test_a_default_camera_the_encoder_was_not_trained_on_is_refused(cli, converted_copy, tmp_path, refused):
    dataset = converted_copy(tmp_path) / "rh20t_cfg3"
    encoder = _encoder(tmp_path, trained_camera_keys=["observation.images.wrist"])
    proc = cli(ENCODE, "--dataset", dataset, "--encoder", encoder, "--out", tmp_path / "out")
    refused(proc, "kepler-encode-dataset", "--camera", "observation.images.wrist", PRIMARY, str(dataset))
    assert not (tmp_path / "out").exists() and not (tmp_path / ".out.kepler-encode").exists()


def test_a_named_camera_of_another_size_and_robot_is_encoded_with_one_warning_line(cli, converted_copy, tmp_path):
    dataset = converted_copy(tmp_path) / "rh20t_cfg3"
    info = _info(dataset)
    height, width = _hw(info, PRIMARY)
    encoder = _encoder(tmp_path, trained_camera_keys=["observation.images.wrist"], trained_frame_sizes=[[height + 1, width]],
                       trained_robot_types=["franka"])
    proc = cli(ENCODE, "--dataset", dataset, "--encoder", encoder, "--out", tmp_path / "out", "--camera", PRIMARY)
    assert proc.returncode == 0, proc.stderr[-3000:]
    warnings = [line for line in proc.stderr.splitlines() if "WARNING" in line]
    assert len(warnings) == 1, proc.stderr[-3000:]
    for part in (f"camera {PRIMARY} (trained on observation.images.wrist)", f"frames {height}x{width} (trained on {height + 1}x{width})",
                 f"robot {info['robot_type']} (trained on franka)", str(dataset)):
        assert part in warnings[0], warnings[0]


def test_a_dataset_like_the_training_data_gets_no_warning(cli, converted_copy, tmp_path):
    dataset = converted_copy(tmp_path) / "rh20t_cfg3"
    info = _info(dataset)
    encoder = _encoder(tmp_path, trained_camera_keys=[PRIMARY], trained_frame_sizes=[_hw(info, PRIMARY)],
                       trained_robot_types=[info["robot_type"]])
    proc = cli(ENCODE, "--dataset", dataset, "--encoder", encoder, "--out", tmp_path / "out", "--drop-cameras")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "WARNING" not in proc.stderr
