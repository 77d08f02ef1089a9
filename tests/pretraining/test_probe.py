"""The learning claim: PT-ViT of the LeJEPA-pretrained backbone reads held-out motor state better than
the same network at its random init (the run's own start, exported with epochs=0)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lerobot_kepler.model.backbone import FrozenViTBackbone
from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig
from lerobot_kepler.data.datasets import find_datasets, load_dataset
from lerobot_kepler.evaluation.extractors import PTViT, extract
from lerobot_kepler.evaluation.targets import motor_target
from lerobot_kepler.metrics import r2_score, ridge_probe


def heldout_motor_r2(folder, converted_root) -> float:
    """Mean over datasets of the held-out motor R^2 of a ridge probe on PT-ViT, fit on train groups."""
    fields = json.loads((folder / "pretrain_config.json").read_text())
    backbone = FrozenViTBackbone(KeplerEncoderConfig(backbone=fields["backbone"], image_size=fields["image_size"],
                                              backbone_weights=str(folder)))
    scores = []
    for root in find_datasets([converted_root]):
        data = load_dataset(root)
        if data.held_out.sum() < 2 or (~data.held_out).sum() < 2:
            continue
        x, y = extract(data, [PTViT(backbone)])["ptvit"], motor_target(data)
        probe = ridge_probe().fit(x[~data.held_out], y[~data.held_out])
        scores.append(r2_score(y[data.held_out], probe.predict(x[data.held_out])))
    assert scores, "no dataset with both train and held-out groups"
    return float(np.mean(scores))


@pytest.mark.slow
def test_pretrained_ptvit_beats_its_random_init_on_heldout_motor(readable_root, tmp_path):
    """The demo's pretraining recipe (PretrainConfig.tiny, 2 local views) against the same network's
    untrained export (epochs=0, the run's own start) on held-out groups."""
    from lerobot_kepler.pretraining import PretrainConfig, pretrain_backbone

    def run(out, epochs):
        return pretrain_backbone(PretrainConfig.tiny(datasets=[str(readable_root)], out=str(out), epochs=epochs,
                                                     max_frames=640, num_local=2, seed=0, progress=False))

    pretrained, random_init = run(tmp_path / "pretrained", 4), run(tmp_path / "random_init", 0)
    trained_r2, control_r2 = heldout_motor_r2(pretrained, readable_root), heldout_motor_r2(random_init, readable_root)
    assert trained_r2 > control_r2, (trained_r2, control_r2)
