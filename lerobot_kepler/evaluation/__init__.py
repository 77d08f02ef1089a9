"""Probe evaluation of frozen features (paper, Experiments): `probe(...)` and `kepler-probe`.

Exports load lazily, so importing one evaluation module does not pull in the report and plotting stack.
"""

__all__ = ["probe", "rankme"]


def __getattr__(name: str):
    if name == "probe":
        from .api import probe

        return probe
    if name == "rankme":
        from lerobot_kepler.metrics import rankme

        return rankme
    raise AttributeError(f"module 'lerobot_kepler.evaluation' has no attribute {name!r}")
