"""`ptvit`: PT-ViT, the mean-pooled frozen patch tokens of a backbone, labelled by where its weights came from.

`backbone_label` never says "pretrained" of a random-init ViT (KeplerEncoderConfig.backbone_weights None)
and names a kepler-pretrain-backbone export as the self-pretrained LeJEPA ViT it is.
"""

from __future__ import annotations

import json
from pathlib import Path

from lerobot_kepler.cli_args import DEFAULT_BACKBONE_ARCH, backbone_fields
from lerobot_kepler.model.backbone import FrozenViTBackbone
from lerobot_kepler.model.configuration_kepler import CONFIG_NAME, KeplerEncoderConfig

from .base import Extractor, backbone_key

PRETRAIN_TAG = "kepler_lejepa"  # pretrained_cfg.tag of a kepler-pretrain-backbone export (pretraining/export.py)


def backbone_label(config: KeplerEncoderConfig) -> str:
    """Where a backbone's weights came from, for report labels: "random-init ViT" (no weights),
    "self-pretrained LeJEPA ViT (<folder>)" (a kepler-pretrain-backbone export), else the weights' name."""
    weights = config.backbone_weights
    if weights is None:
        return "random-init ViT"
    folder = Path(weights)
    card = folder / CONFIG_NAME if folder.is_dir() else folder.with_name(CONFIG_NAME)
    try:
        tag = json.loads(card.read_text()).get("pretrained_cfg", {}).get("tag")
    except (OSError, ValueError, AttributeError):
        tag = None
    return f"self-pretrained LeJEPA ViT ({folder.name})" if tag == PRETRAIN_TAG else f"ViT weights {weights}"


def backbone_config(spec: str | None) -> KeplerEncoderConfig:
    """--backbone: a timm model name, or a .safetensors file / hub id of ViT-B/16 weights (kepler-train's rule)."""
    return KeplerEncoderConfig(**backbone_fields(spec, DEFAULT_BACKBONE_ARCH, None))


class PTViT(Extractor):
    """Mean-pooled frozen patch tokens [B, Dv]; `label` defaults to "PT-ViT (<backbone_label>)"."""

    def __init__(self, backbone: FrozenViTBackbone, name: str = "ptvit", label: str | None = None,
                 config: KeplerEncoderConfig | None = None):
        self.backbone, self.outputs = backbone, (name,)
        self.cache_key = f"{name}-{backbone_key(backbone)[:16]}"
        self.label = label or (f"PT-ViT ({backbone_label(config)})" if config is not None else None)

    def __call__(self, tokens, images, packet):
        return {self.outputs[0]: tokens.mean(1)}
