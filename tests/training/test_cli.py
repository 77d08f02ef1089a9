"""kepler-train's command line: the external interface and the --backbone rule."""

from __future__ import annotations

import pytest

from lerobot_kepler.training.cli import parse_args
from lerobot_kepler.training.objective import DEFAULT_OBJECTIVE, ObjectiveConfig


def test_interface_flags_reach_the_train_config(tmp_path):
    cfg = parse_args(["--dataset", "a", "b", "--out", str(tmp_path), "--epochs", "3", "--batch-size", "64", "--seed", "5",
                      "--variant", "vision_only", "--backbone", "vit_tiny_patch16_224", "--dim", "64", "--queries", "4",
                      "--depth", "1", "--cache", "c"])
    assert (cfg.datasets, cfg.epochs, cfg.batch_size, cfg.seed, cfg.variant, cfg.cache) == (["a", "b"], 3, 64, 5, "vision_only", "c")
    encoder = cfg.encoder_config()
    assert (encoder.backbone, encoder.backbone_weights, encoder.dim, encoder.num_queries, encoder.depth) == (
        "vit_tiny_patch16_224", None, 64, 4, 1)
    defaults = parse_args(["--dataset", "a", "--out", str(tmp_path)])
    assert (defaults.epochs, defaults.batch_size, defaults.lr, defaults.weight_decay) == (40, 256, 1e-3, 1e-4)
    assert (defaults.encoder_config().dim, defaults.encoder_config().num_queries, defaults.encoder_config().depth) == (256, 8, 2)


@pytest.mark.parametrize("given", ["weights/vit.safetensors", "org/vit-weights"])
def test_backbone_weights_take_the_architecture_from_backbone_arch(given, tmp_path):
    cfg = parse_args(["--dataset", "a", "--out", str(tmp_path), "--backbone", given, "--backbone-arch", "vit_small_patch16_224"])
    assert cfg.encoder_config().backbone == "vit_small_patch16_224"
    assert cfg.encoder_config().backbone_weights == given


def test_unknown_variant_is_rejected(tmp_path):
    with pytest.raises(SystemExit):
        parse_args(["--dataset", "a", "--out", str(tmp_path), "--variant", "other"])


def test_objective_flag_selects_a_named_objective_and_target_overrides_it(tmp_path):
    base = ["--dataset", "a", "--out", str(tmp_path)]
    assert parse_args(base).objective == parse_args(base + ["--objective", DEFAULT_OBJECTIVE]).objective
    assert parse_args(base + ["--objective", "paper"]).objective == ObjectiveConfig()  # eq. (2) as written
    assert parse_args(base).precision == "auto" and parse_args(base + ["--precision", "fp32"]).precision == "fp32"
    export = parse_args(base + ["--objective", "export_terms", "--target", "projection", "--variant", "vision_only_views"])
    assert (export.objective.name, export.objective.export_terms, export.objective.target) == ("export_terms", True, "projection")
    assert export.variant == "vision_only_views"
    with pytest.raises(SystemExit):
        parse_args(base + ["--objective", "other"])
    ablation = parse_args(base + ["--no-joint-sigreg"]).objective  # the paper's no-joint-SIGReg ablation
    assert not ablation.joint_sigreg and parse_args(base).objective.joint_sigreg
    assert ablation == ObjectiveConfig.named(DEFAULT_OBJECTIVE, joint_sigreg=False)


def test_image_size_reaches_the_encoder_config_so_the_demos_64_px_backbone_trains_from_the_cli(tmp_path):
    base = ["--dataset", "a", "--out", str(tmp_path), "--tiny", "--backbone", "vit_tiny_patch16_224"]
    assert parse_args(base + ["--image-size", "64"]).encoder_config().image_size == 64
    assert parse_args(base).encoder_config().image_size == 224
    with pytest.raises(SystemExit):
        parse_args(base + ["--image-size", "0"])


@pytest.mark.slow
def test_the_readme_cpu_launch_line_runs_two_processes(converted_root, tiny_cache, tmp_path, free_port):
    """`accelerate launch --num_processes 2` alone starts one process on a machine without a GPU; with
    `--multi_gpu` (accelerate's torchrun launcher, whatever the device) it starts two, on the CPU."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    accelerate = str(Path(sys.executable).with_name("accelerate"))
    proc = subprocess.run([accelerate, "launch", "--multi_gpu", "--num_processes", "2", "--main_process_port", str(free_port),
                           "-m", "lerobot_kepler.training.cli", "--dataset", str(converted_root), "--cache", str(tiny_cache),
                           "--out", str(tmp_path / "run"), "--tiny", "--epochs", "1", "--batch-size", "32", "--no-progress"],
                          capture_output=True, text=True, timeout=600, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert ", 2 processes," in proc.stderr + proc.stdout
    assert (tmp_path / "run" / "pretrained_model" / "model.safetensors").is_file()
