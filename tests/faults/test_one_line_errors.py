"""Tracebacks that are each one `prog: error:` line naming the offender, checked before loading."""

from __future__ import annotations

import json
import shutil

import pytest
import torch

MONITOR = "lerobot_kepler.monitor.cli"


@pytest.fixture(scope="module")
def monitored_encoder(tiny_encoder, tmp_path_factory):
    """A tiny encoder folder with the predictor heads the monitor scores with (untrained: only names matter)."""
    from lerobot_kepler.model.modeling_kepler import KeplerEncoder
    from lerobot_kepler.model.predictors import save_predictors
    from lerobot_kepler.training.objective import DEFAULT_OBJECTIVE, KeplerObjective, ObjectiveConfig

    folder = tmp_path_factory.mktemp("monitored") / "pretrained_model"
    shutil.copytree(tiny_encoder, folder)
    encoder = KeplerEncoder.from_pretrained(folder)
    save_predictors(folder, KeplerObjective(encoder.fuser, ObjectiveConfig.named(DEFAULT_OBJECTIVE)).predictors())
    return folder


@pytest.mark.parametrize("command", ["calibrate", "score", "evaluate"])
def test_monitor_without_its_heads_is_one_line_naming_monitor_safetensors(main_of, tiny_encoder, converted_copy, tmp_path, refused, command):
    data = converted_copy(tmp_path) / "rh20t_cfg3"
    proc = main_of(MONITOR)(command, "--encoder", tiny_encoder, "--dataset", data, "--out", tmp_path / "out")
    refused(proc, "kepler-monitor", "--encoder", "monitor.safetensors", tiny_encoder)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("rate", ["0", "1.5", "1", "-0.1", "nan"])
def test_a_false_alarm_rate_outside_0_1_is_refused_while_parsing(main_of, tmp_path, refused, rate):
    # The encoder and dataset do not even exist: the rate is refused before anything is read.
    proc = main_of(MONITOR)("calibrate", "--encoder", tmp_path / "no_encoder", "--dataset", tmp_path / "no_data",
                            "--out", tmp_path / "calib.json", "--false-alarm-rate", rate)
    refused(proc, "kepler-monitor calibrate", "--false-alarm-rate", rate)  # argparse names the subcommand


def test_episodes_beyond_the_dataset_are_named_before_loading(main_of, monitored_encoder, converted_copy, tmp_path, refused):
    data = converted_copy(tmp_path) / "rh20t_cfg3"
    total = json.loads((data / "meta" / "info.json").read_text())["total_episodes"]
    proc = main_of(MONITOR)("score", "--encoder", monitored_encoder, "--dataset", data, "--out", tmp_path / "s.csv",
                            "--episode-index", 0, 99)
    refused(proc, "kepler-monitor", "--episode-index 99", str(data), f"{total} episodes")
    assert not (tmp_path / "s.csv").exists()


def test_image_size_not_divisible_by_the_patch_is_refused_before_frames_load(main_of, converted_copy, tmp_path, refused):
    data = converted_copy(tmp_path)
    proc = main_of("lerobot_kepler.pretraining.cli")("--dataset", data, "--out", tmp_path / "vit", "--tiny", "--image-size", 60)
    refused(proc, "kepler-pretrain-backbone", "image-size 60", "patch size 8", "56", "64")
    assert not (tmp_path / "vit").exists()


@pytest.mark.skipif(torch.cuda.is_available(), reason="a GPU is visible here")
@pytest.mark.parametrize("device", ["cuda", "cuda:1"])
def test_encode_dataset_on_an_absent_gpu_is_one_line(main_of, tiny_encoder, converted_copy, tmp_path, refused, device):
    data = converted_copy(tmp_path) / "rh20t_cfg3"
    proc = main_of("lerobot_kepler.encode_dataset.cli")("--dataset", data, "--encoder", tiny_encoder, "--out", tmp_path / "enc",
                                                        "--device", device)
    refused(proc, "kepler-encode-dataset", f"--device {device}", "no CUDA GPU")
    assert not (tmp_path / "enc").exists() and not (tmp_path / ".enc.kepler-encode").exists()


@pytest.mark.skipif(torch.cuda.is_available(), reason="a GPU is visible here")
def test_monitor_on_an_absent_gpu_is_one_line(main_of, monitored_encoder, converted_copy, tmp_path, refused):
    data = converted_copy(tmp_path) / "rh20t_cfg3"
    proc = main_of(MONITOR)("score", "--encoder", monitored_encoder, "--dataset", data, "--out", tmp_path / "s.csv", "--device", "cuda")
    refused(proc, "kepler-monitor", "--device cuda", "no CUDA GPU")


def test_a_device_torch_does_not_know_is_one_line(main_of, monitored_encoder, converted_copy, tmp_path, refused):
    data = converted_copy(tmp_path) / "rh20t_cfg3"
    proc = main_of(MONITOR)("score", "--encoder", monitored_encoder, "--dataset", data, "--out", tmp_path / "s.csv", "--device", "gpu0")
    refused(proc, "kepler-monitor", "--device gpu0", "not a torch device")


def test_bf16_where_it_is_not_native_is_one_line(main_of, converted_copy, tmp_path, refused):
    from lerobot_kepler.model.backbone import native_bf16

    if native_bf16():
        pytest.skip("bf16 is native here (tests/lerobot_kepler/model/test_backbone.py checks the refusal itself)")
    data = converted_copy(tmp_path) / "rh20t_cfg3"
    proc = main_of("lerobot_kepler.training.cli")("--dataset", data, "--out", tmp_path / "run", "--tiny", "--precision", "bf16",
                                                  "--epochs", 1, "--no-progress")
    refused(proc, "kepler-train", "bf16", "not native", "auto")
