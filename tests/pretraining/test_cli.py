"""kepler-pretrain-backbone's bad input: one line naming the argument or file, before any work."""

from __future__ import annotations

import logging

import pytest

from lerobot_kepler.pretraining.cli import main, parse_args

from .conftest import CLI_FLAGS


@pytest.fixture(autouse=True)
def _root_logging_restored():
    """main() points the root logger at this test's captured stderr; later tests must not log into it."""
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    yield
    root.handlers[:], root.level = handlers, level


def _error(capsys, argv) -> str:
    with pytest.raises(SystemExit) as exit_info:
        code = main(argv)
        raise SystemExit(code)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 or "usage:" in err
    return err.splitlines()[-1]


def test_a_missing_dataset_is_named(tmp_path, capsys):
    assert "nowhere: no such file or folder" in _error(capsys, ["--dataset", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o")])


def test_a_folder_without_datasets_is_named(tmp_path, capsys):
    assert f"{tmp_path}: neither a LeRobot dataset" in _error(capsys, ["--dataset", str(tmp_path), "--out", str(tmp_path / "o")])


def test_an_unknown_timm_name_is_refused(tmp_path, capsys):
    assert "not a timm model name" in _error(capsys, ["--dataset", str(tmp_path), "--out", str(tmp_path / "o"),
                                                       "--backbone", "vit_nonsense_patch3"])


@pytest.mark.parametrize("flag,value", [("--epochs", "-1"), ("--batch-size", "0"), ("--backbone-kwargs", "[1]"), ("--lr", "nan")])
def test_bad_numbers_name_their_flag(tmp_path, capsys, flag, value):
    assert flag in _error(capsys, ["--dataset", str(tmp_path), "--out", str(tmp_path / "o"), flag, value])


def test_finished_output_is_refused_without_overwrite(pretrained_dir, converted_root, capsys):
    err = _error(capsys, ["--dataset", str(converted_root), "--out", str(pretrained_dir), *CLI_FLAGS])
    assert "model.safetensors: a finished backbone is already here" in err and "--overwrite" in err


def test_flags_reach_the_config(tmp_path):
    cfg = parse_args(["--dataset", str(tmp_path), "--out", "o", "--tiny", "--image-size", "96", "--local-views", "0",
                      "--backbone-weights", "w.safetensors", "--seed", "3"])
    assert (cfg.image_size, cfg.num_local, cfg.backbone_weights, cfg.seed, cfg.backbone) == (96, 0, "w.safetensors", 3,
                                                                                            "vit_tiny_patch16_224")
