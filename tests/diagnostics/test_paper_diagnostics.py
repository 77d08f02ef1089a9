"""The paper's remaining diagnostics on cases with a known answer: register checks (attention vs token
norms, within- vs across-scene consistency), patch-PCA adjacent-patch sharpness, the training-loss figure."""

import json

import numpy as np
import pytest
import torch

from lerobot_kepler import KeplerEncoder, KeplerEncoderConfig
from lerobot_kepler.diagnostics.attention import fuser_attention
from lerobot_kepler.diagnostics.loss_curve import find_log, loss_figure, read_log
from lerobot_kepler.diagnostics.patch_pca import adjacent_sharpness, patch_sharpness
from lerobot_kepler.diagnostics.registers import attention_and_norms, pick_frames, register_stats

from .. import tolerances as tol

PATCHES = 196


def test_attention_equal_to_the_norms_is_the_register_case():
    rng = np.random.default_rng(0)
    norms = rng.uniform(1, 2, size=(24, PATCHES))
    stats = register_stats(norms / norms.sum(1, keepdims=True), norms, np.repeat(np.arange(6), 4), np.zeros(24))
    assert stats["spearman_attention_norm"] == pytest.approx(1.0) and stats["top_k_overlap"] == 1.0
    assert stats["top_k_chance"] == pytest.approx(10 / PATCHES)


def test_scene_following_attention_and_position_fixed_norms_are_told_apart():
    """Attention = a map of its scene + noise; norms = one positional map for every frame + noise: the
    within-scene attention correlation is near 1, across scenes near 0, the norm maps near 1 across
    scenes, and attention is unrelated to the norms (rho ~ 0, top-10 overlap ~ chance)."""
    rng = np.random.default_rng(1)
    scenes, per = 12, 8
    scene = np.repeat(np.arange(scenes), per)
    scene_maps = rng.uniform(size=(scenes, PATCHES))
    attention = scene_maps[scene] + 0.05 * rng.normal(size=(len(scene), PATCHES))
    norms = rng.uniform(size=PATCHES)[None] + 0.05 * rng.normal(size=(len(scene), PATCHES))
    stats = register_stats(attention, norms, scene, np.zeros(len(scene)))
    assert stats["attention_corr_within_scene"] > 0.9 and abs(stats["attention_corr_across_scenes"]) < 0.1
    assert stats["norm_corr_across_scenes"] > 0.9
    assert abs(stats["spearman_attention_norm"]) < 0.1 and stats["top_k_overlap"] < 0.15
    assert stats["n_frames"] == 96 and stats["n_scenes"] == 12


def test_pick_frames_spreads_over_held_out_scenes():
    scene = np.repeat(np.arange(20), 10)
    held = scene % 2 == 0  # 10 held-out scenes of 10 frames
    rows = pick_frames(held, scene, scenes=4, frames_per_scene=3)
    assert held[rows].all() and len(rows) == 12 and len(np.unique(scene[rows])) == 4


def test_fuser_attention_from_cached_tokens_equals_attention_from_images():
    torch.manual_seed(0)
    encoder = KeplerEncoder(KeplerEncoderConfig.tiny()).eval()
    images = torch.randint(0, 255, (2, 3, 64, 64), dtype=torch.uint8)
    tokens = encoder.backbone(images)
    attention, norms = attention_and_norms(encoder, tokens)
    # the same tokens through the fuser twice; attention weights lie in [0, 1]
    np.testing.assert_allclose(attention, fuser_attention(encoder, images).numpy(), rtol=0,
                               atol=tol.encoder_outputs(1.0, encoder, images=False))
    # norms: sums of D non-negative squares in other orders, then a square root
    np.testing.assert_allclose(norms, tokens.norm(dim=-1).numpy(), atol=0, rtol=tol.reordered(tokens.shape[-1] + 1, 1.0, torch.float32))


def test_adjacent_sharpness_of_known_grids():
    assert adjacent_sharpness(np.full((2, 4, 4, 3), 0.3)) == 0.0
    stripes = np.zeros((1, 4, 4, 3))
    stripes[..., 1::2, 0] = 1.0  # every horizontal neighbour differs by 1, every vertical one by 0
    assert adjacent_sharpness(stripes) == pytest.approx(0.5)
    # through the PCA recipe: patch features that vary smoothly over the grid are less sharp than noise
    rng = np.random.default_rng(2)
    yy, xx = np.meshgrid(np.arange(14), np.arange(14), indexing="ij")
    smooth = np.stack([xx, yy, xx * yy / 14.0], -1).reshape(1, PATCHES, 3) @ rng.normal(size=(3, 16))
    scores = patch_sharpness({"smooth": smooth + 0.01 * rng.normal(size=smooth.shape), "noise": rng.normal(size=(1, PATCHES, 16))}, (14, 14))
    assert scores["smooth"] < 0.2 < scores["noise"]


def test_training_loss_figure_draws_the_logged_epochs(tmp_path):
    runs = {}
    for seed, losses in enumerate(([4.3, 3.1, 2.9], [4.2, 3.0, 12.6])):  # the second run spikes at the end (the paper's seed 3)
        run = tmp_path / f"seed{seed}"
        (run / "pretrained_model").mkdir(parents=True)
        lines = [{"epoch": e + 1, "loss": v, "rankme_z_v_heldout": 10.0 + e, "r2_z_v_motor_heldout": 0.1 * e, "note": "x"}
                 for e, v in enumerate(losses)]
        (run / "train_log.jsonl").write_text("\n".join(json.dumps(line) for line in lines) + "\n")
        runs[f"seed {seed}"] = find_log(run / "pretrained_model")  # found from the exported encoder folder
    curves = loss_figure(tmp_path / "loss.png", runs)
    assert curves["seed 1"]["loss"] == [4.2, 3.0, 12.6] and curves["seed 0"]["epoch"] == [1.0, 2.0, 3.0]
    assert "note" not in read_log(runs["seed 0"])  # numeric keys only
    assert (tmp_path / "loss.png").stat().st_size > 10_000
    assert find_log(tmp_path) is None
