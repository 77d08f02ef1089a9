"""Invalid-state monitor: a trained encoder's cross-modal prediction error as a per-frame surprise score.

    from lerobot_kepler.monitor import SurpriseMonitor, calibrate, evaluate, score_dataset

Exports load lazily, so that `kepler-monitor` parses its arguments before torch loads.
"""

from lerobot_kepler._lazy import lazy_exports

_EXPORTS = {
    "calibrate": "lerobot_kepler.monitor.api",
    "evaluate": "lerobot_kepler.monitor.api",
    "load_datasets": "lerobot_kepler.monitor.api",
    "score_dataset": "lerobot_kepler.monitor.api",
    "SurpriseMonitor": "lerobot_kepler.monitor.surprise",
    "StreamScorer": "lerobot_kepler.monitor.surprise",
}
__all__ = ["SurpriseMonitor", "StreamScorer", "calibrate", "evaluate", "load_datasets", "score_dataset"]
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
