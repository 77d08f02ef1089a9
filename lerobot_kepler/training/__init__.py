"""Training of the Kepler encoder: feature cache, objective (eq. (2) + SIGReg), EMA target, trainer.

    from lerobot_kepler.training import TrainConfig, cache_features, train
    cache_features(["out/rh20t"], "cache/vitb16", KeplerEncoderConfig())          # optional: train() caches too
    pretrained = train(TrainConfig(datasets=["out/rh20t"], out="runs/kev01", cache="cache/vitb16"))
    encoder = KeplerEncoder.from_pretrained(pretrained)

CLIs: `kepler-cache` (cache/cli.py) and `kepler-train` (cli.py). Exports load lazily, so that the CLIs
parse their arguments before torch loads (a mistyped option costs well under two seconds).
"""

from lerobot_kepler._lazy import lazy_exports

_EXPORTS = {
    "bytes_per_frame": "lerobot_kepler.training.cache.reader",
    "cache_features": "lerobot_kepler.training.cache.launch",
    "KeplerObjective": "lerobot_kepler.training.objective",
    "ObjectiveConfig": "lerobot_kepler.training.objective",
    "SlicedEppsPulley": "lerobot_kepler.losses.sigreg",
    "TrainConfig": "lerobot_kepler.training.trainer",
    "train": "lerobot_kepler.training.trainer",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
