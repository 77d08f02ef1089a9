"""Diagnostics: attention from the one implementation and timm's own, patch PCA recipe, and every
diagnostic (plus the monitor) on a plain LeRobot dataset that is not a converted RH20T one."""

import json

import numpy as np
import pytest
import torch

from lerobot_kepler import KeplerEncoderConfig, KeplerEncoder
from lerobot_kepler.diagnostics.api import diagnose
from lerobot_kepler.diagnostics.attention import cls_attention, fuser_attention
from lerobot_kepler.diagnostics.patch_pca import pca_rgb
from lerobot_kepler.monitor import SurpriseMonitor, load_datasets, score_dataset


def test_attention_maps_are_distributions_over_patches():
    torch.manual_seed(0)
    encoder = KeplerEncoder(KeplerEncoderConfig.tiny()).eval()
    images = torch.randint(0, 255, (2, 3, 64, 64), dtype=torch.uint8)
    fuser = fuser_attention(encoder, images)  # the remainder of each query's mass is on the null key
    cls = cls_attention(encoder, images)
    assert fuser.shape == cls.shape == (2, 196)
    assert (fuser >= 0).all() and (fuser.sum(1) <= 1 + 1e-5).all() and (fuser.sum(1) > 0.1).all()
    assert (cls >= 0).all() and (cls.sum(1) < 1).all()  # CLS also attends to itself
    assert encoder.backbone.vit.blocks[-1].attn.fused_attn == KeplerEncoder(KeplerEncoderConfig.tiny()).backbone.vit.blocks[-1].attn.fused_attn


def test_patch_pca_recipe_normalises_to_unit_range_on_the_image_grid():
    patches = np.random.default_rng(0).normal(size=(2, 196, 32))
    rgb = pca_rgb(patches, (14, 14), (56, 70))
    assert rgb.shape == (2, 56, 70, 3) and rgb.min() >= 0 and rgb.max() <= 1
    assert 0.4 < (rgb > 0.5).mean() < 0.6  # 2-98 percentile normalisation centres each component


@pytest.mark.slow
def test_every_diagnostic_and_the_monitor_run_on_a_plain_lerobot_dataset(plain_dataset, tiny_encoder_dir, tmp_path):
    result = diagnose(tiny_encoder_dir, plain_dataset, tmp_path / "diag", frames=3, progress=False)
    for name in ("attention.png", "patch_pca.png", "pca_gripper.png", "decodes.png"):
        assert (tmp_path / "diag" / name).stat().st_size > 5_000
    stats = json.loads((tmp_path / "diag" / "diagnostics.json").read_text())
    assert stats["registers"]["n_frames"] > 8 and stats["registers"]["n_patches"] == 196  # held-out frames of several scenes
    assert set(stats["patch_sharpness"]) == {"backbone patch tokens", "Kepler proj_v(x) + e_v"}
    assert "training_loss" not in stats and not (tmp_path / "diag" / "training_loss.png").exists()  # no train_log.jsonl beside it
    assert "top-10 overlap" in (tmp_path / "diag" / "diagnostics.md").read_text()
    decoder = json.loads((tmp_path / "diag" / "decoder.json").read_text())
    assert decoder == json.loads(json.dumps(result["decoder"]))
    # The square's place and size follow the state, so z_v must redraw held-out frames better than
    # the same decoder trained on shuffled latents (which can only learn the mean frame).
    assert decoder["z_v"]["psnr"] > decoder["z_v"]["control"]["psnr"]
    assert decoder["z_v"]["ssim"] > decoder["z_v"]["control"]["ssim"]
    monitor = SurpriseMonitor.from_pretrained(tiny_encoder_dir)
    table = score_dataset(monitor, load_datasets([plain_dataset])[0], progress=False)
    assert len(table) == 96 and np.isfinite(table[["score_v", "score_m"]].to_numpy()).all() and table["score_e"].isna().all()
