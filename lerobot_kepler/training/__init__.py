"""Training of the Kepler encoder: feature cache, objective (eq. (2) + SIGReg), EMA target, trainer.

    from lerobot_kepler.training import TrainConfig, cache_features, train
    cache_features(["out/rh20t"], "cache/vitb16", KeplerEncoderConfig())          # optional: train() caches too
    pretrained = train(TrainConfig(datasets=["out/rh20t"], out="runs/kev01", cache="cache/vitb16"))
    encoder = KeplerEncoder.from_pretrained(pretrained)

CLIs: `kepler-cache` (cache_cli.py) and `kepler-train` (cli.py).
"""

from lerobot_kepler.training.cache import bytes_per_frame, cache_features
from lerobot_kepler.training.objective import KeplerObjective, ObjectiveConfig
from lerobot_kepler.losses.sigreg import SlicedEppsPulley
from lerobot_kepler.training.trainer import TrainConfig, train

__all__ = ["KeplerObjective", "ObjectiveConfig", "SlicedEppsPulley", "TrainConfig", "bytes_per_frame", "cache_features", "train"]
