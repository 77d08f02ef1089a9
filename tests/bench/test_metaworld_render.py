"""The MetaWorld render bench at toy size: one row per render path and size, and its figure is the fast path
beside LeRobot's own env (the fast path's margin, ~12x, dwarfs a shared machine's noise)."""

from __future__ import annotations

import pytest

from bench import metaworld_render
from lerobot_env_kepler.constants import DEFAULT_SIZE


@pytest.mark.slow
def test_rows_and_the_fast_path_beside_lerobots_renderer():
    result = metaworld_render.run(steps=2, sizes=(DEFAULT_SIZE,))
    paths = [(r["path"], r["size"]) for r in result["rows"]]
    assert paths == [(metaworld_render.LEROBOT, 480), ("physics only (no render)", 0),
                     ("kepler_metaworld, default renderer", DEFAULT_SIZE), (metaworld_render.FAST, DEFAULT_SIZE)]
    assert all(r["ms_per_step"] > 0 for r in result["rows"])
    [figure] = result["figures"]
    assert figure["figure"] < figure["reference"]  # the fast path is faster than LeRobot's renderer
    assert figure["ratio"].endswith("x faster") and float(figure["ratio"].split("x")[0]) > 1
