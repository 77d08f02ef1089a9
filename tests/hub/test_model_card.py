"""The encoder's model card: Hugging Face metadata (ModelCard / ModelCardData) that parses back and passes the
hub's metadata checks (card_rules.py), and a body with the usage snippet and the architecture facts."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
from huggingface_hub import ModelCard, ModelCardData

from lerobot_kepler import KeplerEncoder, KeplerEncoderConfig

from .card_rules import card_errors

PYPROJECT = tomllib.loads((Path(__file__).resolve().parents[2] / "pyproject.toml").read_text())["project"]
TRAINED = dict(trained_datasets=["pusht_converted", "rh20t_cfg1"], trained_camera_keys=["observation.images.primary"],
               trained_frame_sizes=[[96, 128]], trained_robot_types=["franka", "ur5"])


@pytest.fixture(scope="module")
def saved(tmp_path_factory) -> Path:
    return KeplerEncoder(KeplerEncoderConfig.tiny(image_size=64, **TRAINED)).save_pretrained(tmp_path_factory.mktemp("encoder"))


def test_metadata_parses_back_with_every_field(saved):
    data = ModelCard.load(saved / "README.md").data
    assert data.license == PYPROJECT["license"].lower() == "apache-2.0"
    assert data.library_name == PYPROJECT["name"]  # the pip distribution that loads it
    assert data.pipeline_tag == "feature-extraction"
    assert {"robotics", "lerobot", "kepler-encoder", "pytorch_model_hub_mixin"} <= set(data.tags)
    assert data.datasets == TRAINED["trained_datasets"]


def test_body_has_the_usage_snippet_and_the_architecture(saved):
    text = ModelCard.load(saved / "README.md").text
    assert 'KeplerEncoder.from_pretrained("<this repo or folder>")' in text and "encode_images" in text
    assert "`vit_tiny_patch16_224` (weights included)" in text and "d=64, M=8 queries, L=2 blocks, 8 heads" in text
    parameters = KeplerEncoder.from_pretrained(saved).num_trainable_parameters()
    assert f"trainable (fuser) parameters: {parameters:,}" in text
    assert "datasets pusht_converted, rh20t_cfg1; cameras observation.images.primary; robots franka, ur5; frame sizes 96x128" in text


def test_card_passes_the_hub_metadata_checks(saved):
    content = (saved / "README.md").read_text()
    assert card_errors(content) == []
    data = ModelCard(content).data.to_dict()
    assert ModelCardData(**data).to_dict() == data


@pytest.mark.parametrize("field, value, said", [("license", "Apache-2.0", "license"), ("license", "kepler-license", "license"),
                                                ("pipeline_tag", "robot-arm-control", "pipeline_tag"), ("datasets", [""], "datasets")])
def test_the_checks_refuse_what_the_hub_refuses(saved, field, value, said):
    card = ModelCard.load(saved / "README.md")
    setattr(card.data, field, value)
    errors = card_errors(str(card))
    assert len(errors) == 1 and said in errors[0]
    assert card_errors("---\nlicense: [unclosed\n---\ntext") != []


def test_an_encoder_without_recorded_datasets_has_no_datasets_field(tmp_path):
    folder = KeplerEncoder(KeplerEncoderConfig.tiny(image_size=64)).save_pretrained(tmp_path / "plain")
    card = ModelCard.load(folder / "README.md")
    assert card.data.datasets is None and "trained on" not in card.text
    assert card_errors(str(card)) == []


def test_saving_again_replaces_the_card(tmp_path):
    folder = tmp_path / "encoder"
    KeplerEncoder(KeplerEncoderConfig.tiny(image_size=64, **TRAINED)).save_pretrained(folder)
    KeplerEncoder(KeplerEncoderConfig.tiny(image_size=64, trained_datasets=["other"])).save_pretrained(folder)
    assert ModelCard.load(folder / "README.md").data.datasets == ["other"]  # not the first save's card
