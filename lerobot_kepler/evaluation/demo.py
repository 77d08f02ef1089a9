"""The demo's probe report: a trained Kepler encoder against PT-ViT and PCA-256, as the main table."""

from __future__ import annotations

from pathlib import Path

from .api import probe
from .report import main_table_markdown


def demo_main_table(datasets, encoder_dir: str | Path, out: str | Path, n_boot: int = 200, **kwargs) -> str:
    """Probe `encoder_dir`'s z_v, PT-ViT (the encoder's own frozen backbone) and PCA-256 on the
    held-out rows of `datasets`; writes the full report to `out` and returns the main table (Markdown)."""
    records = probe(datasets, f"kepler:{encoder_dir},ptvit,pca256", out, experiments=["main"], n_boot=n_boot, **kwargs)
    return main_table_markdown(records)
