"""Probe evaluation of frozen features (paper, Experiments): `probe(...)` and `kepler-probe`."""

from .api import probe
from .demo import demo_main_table
from .metrics import rankme

__all__ = ["probe", "demo_main_table", "rankme"]
