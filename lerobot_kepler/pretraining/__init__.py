"""LeJEPA pretraining of a timm ViT backbone on the camera frames of LeRobot datasets.

    from lerobot_kepler.pretraining import PretrainConfig, pretrain_backbone
    folder = pretrain_backbone(PretrainConfig.tiny(datasets=["out/rh20t"], out="runs/vit_lejepa"))
    KeplerEncoderConfig(**PretrainConfig.tiny(...).kepler_config_fields())   # the encoder on that backbone

CLI: `kepler-pretrain-backbone` (cli.py). It stands beside training/ and evaluation/ and imports neither: its epoch
runner and checkpoints are the engine's (engine/), which the encoder trainer runs too.
Exports load lazily, so that the CLI parses its arguments before torch and timm load.
"""

from importlib import import_module

_EXPORTS = {
    "PretrainConfig": "lerobot_kepler.pretraining.configuration_pretrain",
    "pretrain_backbone": "lerobot_kepler.pretraining.trainer",
}
__all__ = ["PretrainConfig", "pretrain_backbone"]


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'lerobot_kepler.pretraining' has no attribute {name!r}")
