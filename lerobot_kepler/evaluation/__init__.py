"""Probe evaluation of frozen features (paper, Experiments): `probe(...)` and `kepler-probe`.

Exports load lazily, so importing one evaluation module does not pull in the report and plotting stack.
"""

from lerobot_kepler._lazy import lazy_exports

_EXPORTS = {
    "probe": "lerobot_kepler.evaluation.api",
    "rankme": "lerobot_kepler.metrics",
}
__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
