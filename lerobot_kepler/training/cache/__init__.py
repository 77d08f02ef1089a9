"""Feature cache: the frozen backbone's patch tokens for every frame, plus the chunk-packet fields, so that
training and the probes never run the backbone again.

    from lerobot_kepler.training.cache import bytes_per_frame, cache_features, open_dataset
    cache_features(["out/rh20t"], "cache/vitb16", KeplerEncoderConfig())   # resumable; torchrun ranks split it
    fields, shards = open_dataset("cache/vitb16", "rh20t_cfg3")            # rows.npz fields, per shard [rows, N_v, D_v]

One job per module: manifest.py (the folder's layout and manifest), token_shards.py (the token files and the
pass that fills one), steps.py (prepare, fill, finalize), launch.py (`cache_features`: one process or the
ranks of a torchrun launch), pipeline.py (the same steps as datatrove tasks), reader.py (reading a complete
cache), cli.py (`kepler-cache`). Exports load lazily, so that the CLI parses its arguments before torch loads.
"""

from lerobot_kepler._lazy import lazy_exports

_EXPORTS = {
    "bytes_per_frame": "lerobot_kepler.training.cache.reader",
    "cache_features": "lerobot_kepler.training.cache.launch",
    "open_dataset": "lerobot_kepler.training.cache.reader",
    "read_manifest": "lerobot_kepler.training.cache.manifest",
}
__all__ = sorted(_EXPORTS)

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
