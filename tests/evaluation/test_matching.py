"""Matched arms (evaluation.matching): which settings two runs differ in, from train_config.json."""

import json

import pytest

from lerobot_kepler.evaluation.matching import describe, differences, matched, train_config


def _config(**changes):
    base = {"epochs": 20, "seed": 0, "batch_size": 64, "variant": "fused", "out": "runs/a", "progress": True,
            "encoder": {"backbone": "vit_tiny_patch16_224", "backbone_weights": "demo_out/backbone"},
            "objective": {"name": "export_terms", "target_norm": "batch", "sigreg_latents": "z+z_v"}}
    for key, value in changes.items():
        if "." in key:
            outer, inner = key.split(".")
            base[outer] = {**base[outer], inner: value}
        else:
            base[key] = value
    return base


def test_the_vision_only_control_under_the_same_recipe_differs_in_variant_only():
    kepler, control = _config(), _config(variant="vision_only", out="runs/vo", progress=False)  # out/progress: no effect on weights
    assert differences(kepler, control) == {"variant": ("fused", "vision_only")}
    assert matched(kepler, control, "state in training") == (True, {})


def test_a_control_under_another_objective_or_recipe_is_not_matched():
    """The issue-19 confound: the demo's control trained with `paper` while Kepler used export_terms."""
    paper = _config(variant="vision_only", **{"objective.name": "paper", "objective.target_norm": "none", "objective.sigreg_latents": "z"})
    ok, other = matched(_config(), paper, "state in training")
    assert not ok and set(other) == {"objective.name", "objective.target_norm", "objective.sigreg_latents"}
    assert "objective.name export_terms vs paper" in describe(other)
    ok, other = matched(_config(), _config(variant="vision_only", epochs=6, **{"encoder.backbone_weights": None}), "state in training")
    assert not ok and set(other) == {"epochs", "encoder.backbone_weights"}
    # the objective factor allows every objective setting, and nothing else
    assert matched(_config(), _config(**{"objective.name": "paper", "objective.target_norm": "none"}), "objective")[0]
    assert not matched(_config(), _config(seed=1, **{"objective.name": "paper"}), "objective")[0]
    with pytest.raises(ValueError, match="unknown factor"):
        matched(_config(), _config(), "colour")


def test_train_config_is_found_from_the_run_folder_or_its_pretrained_model(tmp_path):
    (tmp_path / "pretrained_model").mkdir()
    (tmp_path / "train_config.json").write_text(json.dumps(_config()))
    assert train_config(tmp_path) == train_config(tmp_path / "pretrained_model") == _config()
    assert train_config(tmp_path / "pretrained_model" / "nowhere") is None


@pytest.mark.slow
def test_the_demo_recipe_trains_a_matched_control_whose_state_terms_are_zero(converted_root, tiny_cache, tmp_path):
    """The demo's two arms (examples/demo.py): the same default objective, fused and vision_only. The
    control's state terms have no sample (state masked in every step) and add exactly 0."""
    from lerobot_kepler.training import TrainConfig, train
    from lerobot_kepler.training.objective import DEFAULT_OBJECTIVE, ObjectiveConfig
    from lerobot_kepler.training.trainer import LOG_FILE

    runs = {v: train(TrainConfig(datasets=[str(converted_root)], out=str(tmp_path / v), cache=str(tiny_cache), tiny=True,
                                 variant=v, epochs=1, batch_size=64, progress=False, objective=ObjectiveConfig.named(DEFAULT_OBJECTIVE)))
            for v in ("fused", "vision_only")}
    assert matched(train_config(runs["fused"]), train_config(runs["vision_only"]), "state in training") == (True, {})
    logs = {v: json.loads((tmp_path / v / LOG_FILE).read_text().splitlines()[-1]) for v in runs}
    state_terms = ("pred_m", "pred_e", "pred_m_zv", "pred_e_zv", "sigreg_m", "sigreg_e")
    assert all(logs["vision_only"][t] == 0.0 for t in state_terms)
    assert all(logs["fused"][t] > 0.0 for t in state_terms) and logs["vision_only"]["pred_v"] > 0.0
