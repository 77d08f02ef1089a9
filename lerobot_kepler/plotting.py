"""pyplot on the Agg backend, the one place that picks it: every figure this package draws is a PNG file,
so no display is needed and a GUI backend found in the environment must not be started (headless CI,
cluster nodes). Import `plt` from here instead of `matplotlib.pyplot`."""

from __future__ import annotations

import importlib

import matplotlib

matplotlib.use("Agg")
plt = importlib.import_module("matplotlib.pyplot")  # after use(): pyplot binds its backend on import

__all__ = ["plt"]
