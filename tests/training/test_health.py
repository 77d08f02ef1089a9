"""The per-epoch held-out health entries of a run with a scene: z_v's ridge R^2 on the present scene entries."""

from __future__ import annotations

import math

import numpy as np

from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
from lerobot_kepler.model.fuser import KeplerFuser
from lerobot_kepler.spec import features as kf
from lerobot_kepler.training.data import CachedRows
from lerobot_kepler.training.health import heldout_health, scene_targets
from lerobot_kepler.training.objective import KeplerObjective, ObjectiveConfig

from .test_data import NAMES, _cache_with_a_scene


def _objective(rows: CachedRows, scene_dim: int) -> KeplerObjective:
    vision_dim = rows.batch(np.arange(1))["vision_tokens"].shape[-1]
    config = KeplerEncoderConfig(vision_dim=vision_dim, dim=32, heads=4, scene_dim=scene_dim)
    return KeplerObjective(KeplerFuser(config), ObjectiveConfig(num_slices=64, min_sigreg_samples=8))


def test_a_run_with_a_scene_logs_z_vs_scene_r2_on_the_present_entries(tiny_cache, tmp_path):
    cache, scene = _cache_with_a_scene(tiny_cache, tmp_path, NAMES[1], width=4)
    rows = CachedRows(cache, NAMES[:3], kf.SCENE_STATE, scene_dim=6)
    # the targets: the column where present, zero at its padded entry, the encoder's extra width and other datasets
    targets = scene_targets(rows, np.arange(len(rows)))
    with_scene = rows.dataset_id == 1
    np.testing.assert_array_equal(targets[with_scene, :3], scene[:, :3])
    assert not targets[with_scene, 3:].any() and not targets[~with_scene].any()
    scene_rows = np.flatnonzero(with_scene)  # both sides need the scene, or no column varies on both (NaN)
    train, heldout = scene_rows[::2], scene_rows[1::2]
    health = heldout_health(_objective(rows, 6), rows, train, heldout, "cpu", state_masked=False)
    assert math.isfinite(health["r2_z_v_scene_heldout"]) and health["r2_z_v_scene_heldout"] <= 1
    plain = CachedRows(cache, NAMES[:3])  # no scene asked for: no entry
    assert "r2_z_v_scene_heldout" not in heldout_health(_objective(plain, 0), plain, train, heldout, "cpu", state_masked=False)
