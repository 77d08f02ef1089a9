"""Invalid-state monitor: a trained encoder's cross-modal prediction error as a per-frame surprise score.

    from lerobot_kepler.monitor import SurpriseMonitor, calibrate, evaluate, score_dataset

Exports load lazily, so that `kepler-monitor` parses its arguments before torch loads.
"""

from importlib import import_module

_EXPORTS = {
    "calibrate": "lerobot_kepler.monitor.api",
    "evaluate": "lerobot_kepler.monitor.api",
    "load_datasets": "lerobot_kepler.monitor.api",
    "score_dataset": "lerobot_kepler.monitor.api",
    "SurpriseMonitor": "lerobot_kepler.monitor.surprise",
    "StreamScorer": "lerobot_kepler.monitor.surprise",
}
__all__ = ["SurpriseMonitor", "StreamScorer", "calibrate", "evaluate", "load_datasets", "score_dataset"]


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'lerobot_kepler.monitor' has no attribute {name!r}")
