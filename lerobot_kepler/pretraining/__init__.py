"""LeJEPA pretraining of a timm ViT backbone on the camera frames of LeRobot datasets.

    from lerobot_kepler.pretraining import PretrainConfig, pretrain_backbone
    folder = pretrain_backbone(PretrainConfig.tiny(datasets=["out/rh20t"], out="runs/vit_lejepa"))
    KeplerEncoderConfig(**PretrainConfig.tiny(...).kepler_config_fields())   # the encoder on that backbone

CLI: `kepler-pretrain-backbone` (cli.py). It stands beside training/ and evaluation/ and imports neither: its epoch
runner and checkpoints are the engine's (engine/), which the encoder trainer runs too.
Exports load lazily, so that the CLI parses its arguments before torch and timm load.
"""

from lerobot_kepler._lazy import lazy_exports

_EXPORTS = {
    "PretrainConfig": "lerobot_kepler.pretraining.configuration_pretrain",
    "pretrain_backbone": "lerobot_kepler.pretraining.trainer",
}
__all__ = ["PretrainConfig", "pretrain_backbone"]
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
