"""Write a pretrained backbone as a timm hub folder: model.safetensors + config.json + README.md.

Files come from timm's own exporter (`timm.models.save_for_hf`): the state dict of the plain timm
model (num_classes=0, no projector) and timm's hub config (`architecture`, `num_classes`,
`pretrained_cfg`, and `model_args` with every constructor override such as depth, patch_size,
img_size). So the folder loads as it is with
`timm.create_model("local-dir:DIR", pretrained=True)`, with
`timm.create_model(NAME, pretrained=True, pretrained_cfg_overlay=dict(file="DIR/model.safetensors"), num_classes=0, **model_args)`,
through `--backbone-weights DIR` and `KeplerEncoderConfig(backbone=NAME, backbone_weights=DIR)`, and from a hub repo holding it.
"""

from __future__ import annotations

import json
from pathlib import Path

import timm
from timm.models import save_for_hf
from timm.models._hub import generate_readme  # timm's model-card writer (not re-exported by timm.models)
from torch import nn

from lerobot_kepler.model.backbone import IMAGENET_MEAN, IMAGENET_STD
from lerobot_kepler.pretraining.configuration_pretrain import PretrainConfig

WEIGHTS_FILE, CONFIG_FILE, CARD_FILE = "model.safetensors", "config.json", "README.md"
EXPORT_FILES = (WEIGHTS_FILE, CONFIG_FILE, CARD_FILE)


def _card(cfg: PretrainConfig, architecture: str, model_args: dict, summary: dict) -> str:
    kepler = {"backbone": architecture, "image_size": cfg.image_size}  # backbone_kwargs come from config.json
    usage = (
        "```python\n"
        "import timm\n"
        f'vit = timm.create_model("local-dir:{cfg.out}", pretrained=True)  # or the hub repo holding this folder\n'
        "tokens = vit.forward_features(images)[:, vit.num_prefix_tokens:]  # patch tokens\n\n"
        "from lerobot_kepler.model.configuration_kepler import KeplerEncoderConfig\n"
        f"config = KeplerEncoderConfig(**{kepler!r}, backbone_weights={cfg.out!r})\n"
        "```\n"
        f"Command line: `kepler-train --backbone {architecture} --backbone-weights {cfg.out}` "
        f"(an encoder image size other than {cfg.image_size} resamples the position embedding).\n"
    )
    details = {
        "Model type": "Image feature backbone (ViT patch tokens), self-supervised with LeJEPA",
        "Architecture": f"{architecture} {json.dumps(model_args)}",
        "Started from": cfg.backbone_weights or "random initialisation",
        "Objective": (f"LeJEPA: {cfg.num_global} global ({cfg.image_size} px) + {cfg.num_local} local views; every view "
                      f"predicts the mean global embedding, + SIGReg, lambda {cfg.lam}"),
        "Embedding trained": "mean-pooled patch tokens (after the final norm), projector MLP dropped at export",
        "Training": (f"{cfg.epochs} epochs, batch {cfg.batch_size}, AdamW lr {cfg.learning_rate:g} wd {cfg.weight_decay}, "
                     f"warm-up {cfg.warmup_epochs} epoch(s) then cosine, seed {cfg.seed}"),
        "Data (train groups only)": list(summary.get("sources", [])),
        "Final epoch": {k: v for k, v in summary.get("last_epoch", {}).items() if isinstance(v, (int, float))},
    }
    card = {"description": "A ViT pretrained by `kepler-pretrain-backbone` (lerobot-kepler) on robot camera frames.",
            "details": details, "usage": usage, "tags": ["image-feature-extraction", "timm", "lejepa", "lerobot"],
            "license": "apache-2.0"}
    return generate_readme(card, f"{architecture} (LeJEPA, self-pretrained)", task_name="image-feature-extraction")


def export_backbone(vit: nn.Module, cfg: PretrainConfig, architecture: str, kwargs: dict, summary: dict) -> Path:
    """Save `vit`'s weights as the plain timm model `architecture(**kwargs)` in cfg.out; returns the folder."""
    # The static-size model users rebuild (no dynamic_img_size), without classifier.
    plain = timm.create_model(architecture, pretrained=False, num_classes=0, img_size=cfg.image_size, **kwargs)
    plain.load_state_dict(vit.state_dict())  # strict: the exported keys are exactly timm's
    out = Path(cfg.out)
    # Preprocessing of these weights (the source tag's, e.g. mean 0.5, would be wrong): ImageNet statistics on
    # the whole frame squashed to image_size, as frame_set.py and the Kepler backbone feed it.
    preprocessing = {"tag": "kepler_lejepa", "mean": IMAGENET_MEAN, "std": IMAGENET_STD, "crop_pct": 1.0,
                     "interpolation": "bilinear"}
    save_for_hf(plain, out, model_config={"pretrained_cfg": preprocessing}, safe_serialization=True)
    model_args = json.loads((out / CONFIG_FILE).read_text()).get("model_args", {})
    (out / CARD_FILE).write_text(_card(cfg, architecture, model_args, summary))
    return out

