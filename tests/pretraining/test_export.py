"""The output folder is a timm hub folder: timm and Kepler load it as it is, backbone only."""

from __future__ import annotations

import json

import timm
import torch
from safetensors.torch import load_file

from lerobot_kepler.model.backbone import IMAGENET_MEAN, FrozenViTBackbone
from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig

from .. import tolerances as tol
from .conftest import TEST_RUN


def _images(n=4, seed=0):
    return torch.randint(0, 256, (n, 3, 48, 64), dtype=torch.uint8, generator=torch.Generator().manual_seed(seed))


def test_config_json_is_timm_hub_layout_with_what_rebuilds_the_model(pretrained_dir):
    config = json.loads((pretrained_dir / "config.json").read_text())
    assert config["architecture"] == "vit_tiny_patch16_224" and config["num_classes"] == 0
    assert {"depth": 2, "patch_size": 8}.items() <= config["model_args"].items()
    assert list(config["model_args"]["img_size"]) == [TEST_RUN["image_size"]] * 2
    assert tuple(config["pretrained_cfg"]["mean"]) == IMAGENET_MEAN  # what the weights were trained with
    card = (pretrained_dir / "README.md").read_text()
    assert "library_name: timm" in card and "LeJEPA" in card and "backbone_weights" in card


def test_weights_are_the_plain_timm_backbone_and_were_trained(pretrained_dir, random_init_dir):
    trained, start = load_file(str(pretrained_dir / "model.safetensors")), load_file(str(random_init_dir / "model.safetensors"))
    plain = timm.create_model("vit_tiny_patch16_224", num_classes=0, img_size=32, depth=2, patch_size=8)
    assert trained.keys() == plain.state_dict().keys()  # no projector, no head
    assert not any(k.startswith("projector") for k in trained)
    assert not torch.equal(trained["blocks.0.attn.qkv.weight"], start["blocks.0.attn.qkv.weight"])


def test_timm_loads_the_file_and_the_folder(pretrained_dir):
    weights = load_file(str(pretrained_dir / "model.safetensors"))
    by_file = timm.create_model("vit_tiny_patch16_224", pretrained=True, num_classes=0, img_size=32, depth=2, patch_size=8,
                                pretrained_cfg_overlay=dict(file=str(pretrained_dir / "model.safetensors")))
    by_folder = timm.create_model(f"local-dir:{pretrained_dir}", pretrained=True)
    for model in (by_file, by_folder):
        state = model.state_dict()
        assert all(torch.equal(state[k], v) for k, v in weights.items())


def test_kepler_config_takes_the_folder_and_its_tokens_are_timms(pretrained_dir):
    fields = json.loads((pretrained_dir / "pretrain_config.json").read_text())
    config = KeplerEncoderConfig(backbone=fields["backbone"], backbone_kwargs=fields["model_kwargs"], image_size=fields["image_size"],
                          backbone_weights=str(pretrained_dir), backbone_precision="fp32")
    backbone = FrozenViTBackbone(config)
    vit = timm.create_model(f"local-dir:{pretrained_dir}", pretrained=True).eval()
    images = _images()
    with torch.no_grad():
        expected = vit.forward_features(backbone.preprocess(images))[:, vit.num_prefix_tokens:]
    assert backbone(images).shape == (4, 16, 192)
    tokens = backbone(images)  # the same fp32 ViT as timm's, through the backbone's own forward
    torch.testing.assert_close(tokens, expected, rtol=0, atol=tol.network(expected.abs().max(), *tol.matrix_products(vit, tokens.shape[1] + 1)))
