"""Real timm checkpoints as backbones: hub layout made by timm itself (classifier head + config.json),
served by the local hub, loaded by repo id, pretrained tag, `hf-hub:` name and as a local file; the
tokens are timm's own patch tokens. Shrunk architectures (depth 1, width 48) keep this fast."""

from __future__ import annotations

from pathlib import Path

import huggingface_hub
import pytest
import timm
import timm.models._hub
import torch
from timm.models._hub import save_for_hf

from lerobot_kepler import KeplerEncoderConfig, KeplerEncoder
from lerobot_kepler.model.backbone import FrozenViTBackbone

SMALL = {"depth": 1, "embed_dim": 48, "num_heads": 2}
# (timm name with its pretrained tag, patch tokens at 224 px, prefix tokens): a ViT-B/16 ImageNet
# classifier (class token, 1000-class head) and a DINOv2 ViT-S/14 with 4 register tokens (patch 14).
MODELS = [("vit_base_patch16_224.augreg2_in21k_ft_in1k", 196, 1), ("vit_small_patch14_reg4_dinov2.lvd142m", 256, 5)]


def _timm_checkpoint(folder: Path, name: str, num_classes: int = 1000, seed: int = 0) -> torch.nn.Module:
    """A checkpoint as timm's hub export writes it: model.safetensors (head included) + config.json."""
    torch.manual_seed(seed)
    model = timm.create_model(name, pretrained=False, num_classes=num_classes, img_size=224, **SMALL).eval()
    save_for_hf(model, folder, safe_serialization=True)
    return model


def _timm_tokens(model: torch.nn.Module, backbone: FrozenViTBackbone, images: torch.Tensor) -> torch.Tensor:
    """timm's own patch tokens of the same input, the reference the backbone must reproduce."""
    with torch.no_grad():
        return model.forward_features(backbone.preprocess(images))[:, model.num_prefix_tokens :]


@pytest.fixture(scope="module")
def images():
    return torch.randint(0, 256, (2, 3, 96, 128), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))


@pytest.mark.parametrize("name,num_tokens,prefix", MODELS)
def test_timm_hub_checkpoint_loads_by_repo_id_and_as_a_file(local_hub, tmp_path, images, name, num_tokens, prefix):
    model = _timm_checkpoint(tmp_path / "export", name)
    assert model.num_prefix_tokens == prefix and "head.weight" in model.state_dict()
    local_hub.publish(tmp_path / "export", "kepler-tests/timm-vit")
    architecture = name.split(".")[0]

    by_repo = KeplerEncoderConfig(backbone=architecture, backbone_weights="kepler-tests/timm-vit", backbone_precision="fp32")
    backbone = FrozenViTBackbone(by_repo)
    assert by_repo.backbone_kwargs == {**SMALL, "in_chans": 3, "global_pool": "token"}  # read from config.json
    tokens = backbone(images)
    assert tokens.shape == (2, num_tokens, SMALL["embed_dim"]) and backbone.num_tokens == num_tokens
    torch.testing.assert_close(tokens, _timm_tokens(model, backbone, images), rtol=0, atol=0)

    as_file = FrozenViTBackbone(KeplerEncoderConfig(backbone=name, backbone_kwargs=SMALL, backbone_precision="fp32",
                                             backbone_weights=str(tmp_path / "export" / "model.safetensors")))
    assert torch.equal(as_file(images), tokens)
    assert as_file.weights_hash() == backbone.weights_hash()


@pytest.mark.parametrize("name,num_tokens,prefix", MODELS[1:])
def test_pretrained_tag_and_hf_hub_name_download_their_repo(local_hub, tmp_path, images, name, num_tokens, prefix):
    """The tag's weights live at timm's hub id (timm/<name>); an hf-hub: name carries its architecture."""
    model = _timm_checkpoint(tmp_path / "export", name, num_classes=0)
    local_hub.publish(tmp_path / "export", f"timm/{name}")
    by_tag = FrozenViTBackbone(KeplerEncoderConfig(backbone=name, backbone_kwargs=SMALL, backbone_precision="fp32"))
    expected = _timm_tokens(model, by_tag, images)
    assert torch.equal(by_tag(images), expected)

    config = KeplerEncoderConfig(backbone=f"hf-hub:timm/{name}", backbone_precision="fp32")
    by_name = FrozenViTBackbone(config)
    assert torch.equal(by_name(images), expected)
    # Normalised so the config alone rebuilds the architecture: no hf-hub: lookup is needed again.
    assert (config.backbone, config.backbone_weights) == (name.split(".")[0], f"timm/{name}")


def test_self_contained_encoder_with_a_tagged_backbone_loads_offline(local_hub, tmp_path, images, monkeypatch):
    name = MODELS[1][0]
    _timm_checkpoint(tmp_path / "export", name, num_classes=0, seed=1)  # another commit than the test above
    local_hub.publish(tmp_path / "export", f"timm/{name}")
    encoder = KeplerEncoder(KeplerEncoderConfig.tiny(backbone=name, backbone_kwargs=SMALL))
    saved = encoder.save_pretrained(tmp_path / "encoder")

    def no_network(*args, **kwargs):
        raise AssertionError(f"download attempted: {args}")

    monkeypatch.setattr(huggingface_hub, "hf_hub_download", no_network)
    monkeypatch.setattr(timm.models._hub, "hf_hub_download", no_network)
    reloaded = KeplerEncoder.from_pretrained(saved)
    with torch.no_grad():
        assert torch.equal(reloaded.encode_images(images), encoder.encode_images(images))


def test_weights_of_another_architecture_are_one_error_naming_file_and_keys(local_hub, tmp_path):
    _timm_checkpoint(tmp_path / "export", MODELS[0][0])
    local_hub.publish(tmp_path / "export", "kepler-tests/timm-vit-b")
    deeper = KeplerEncoderConfig(backbone="vit_base_patch16_224", backbone_weights="kepler-tests/timm-vit-b",
                          backbone_kwargs={"depth": 2})
    with pytest.raises(ValueError, match=r"model\.safetensors \(kepler-tests/timm-vit-b\): backbone weights do not fit.*missing \['blocks\.1\.") as err:
        FrozenViTBackbone(deeper)
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match="holds a vit_base_patch16_224 backbone, but backbone is vit_small"):
        FrozenViTBackbone(KeplerEncoderConfig(backbone="vit_small_patch16_224", backbone_weights=str(tmp_path / "export")))
