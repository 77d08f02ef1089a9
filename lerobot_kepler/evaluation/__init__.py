"""Probe evaluation of frozen features (paper, Experiments): `probe(...)` and `kepler-probe`.

Exports load lazily: the trainer imports `evaluation.data` and `evaluation.metrics` without pulling
in the report and plotting stack.
"""

__all__ = ["probe", "demo_main_table", "rankme"]


def __getattr__(name: str):
    if name == "probe":
        from .api import probe

        return probe
    if name == "demo_main_table":
        from .demo import demo_main_table

        return demo_main_table
    if name == "rankme":
        from .metrics import rankme

        return rankme
    raise AttributeError(f"module 'lerobot_kepler.evaluation' has no attribute {name!r}")
