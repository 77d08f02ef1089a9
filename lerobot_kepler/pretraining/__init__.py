"""LeJEPA pretraining of a timm ViT backbone on the camera frames of LeRobot datasets.

    from lerobot_kepler.pretraining import PretrainConfig, pretrain_backbone
    folder = pretrain_backbone(PretrainConfig.tiny(datasets=["out/rh20t"], out="runs/vit_lejepa"))
    KeplerEncoderConfig(**PretrainConfig.tiny(...).kepler_config_fields())   # the encoder on that backbone

CLI: `kepler-pretrain-backbone` (cli.py). A training-level package: it never imports evaluation/.
"""

from lerobot_kepler.pretraining.configuration_pretrain import PretrainConfig
from lerobot_kepler.pretraining.trainer import pretrain_backbone

__all__ = ["PretrainConfig", "pretrain_backbone"]
