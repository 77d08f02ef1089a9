"""Group-held-out splits: deterministic, stable when groups come and go, ~30% test and ~15% validation per configuration."""

from __future__ import annotations

import numpy as np
import pandas as pd

from converters.rh20t.splits import COLUMNS, group_hash, splits_table
from lerobot_kepler.spec.split_hash import TEST_FRACTION, VAL_FRACTION


def _groups(n_per_cfg: int, seed: int = 0) -> list[tuple[int, int, int]]:
    rng = np.random.default_rng(seed)
    return [(cfg, int(t), int(u)) for cfg in range(1, 8) for t, u in rng.integers(1, 241, (n_per_cfg, 2))]


def test_split_depends_on_the_group_key_only():
    groups = _groups(80)
    full = splits_table(groups).set_index(["cfg", "task", "user"])
    rng = np.random.default_rng(1)
    subset = [groups[i] for i in rng.choice(len(groups), len(groups) // 3, replace=False)]
    part = splits_table(subset + [(1, 999, 999)]).set_index(["cfg", "task", "user"])  # plus a new group
    shared = part.index.intersection(full.index)
    assert len(shared) == len(set(subset))
    pd.testing.assert_series_equal(part.loc[shared, "split"], full.loc[shared, "split"])
    pd.testing.assert_frame_equal(splits_table(groups), splits_table(list(reversed(groups))))


def test_about_thirty_percent_test_and_fifteen_validation_per_configuration():
    n = 400
    table = splits_table(_groups(n))
    for side, p in [("test", TEST_FRACTION), ("val", VAL_FRACTION)]:
        fractions = (table["split"] == side).groupby(table["cfg"]).mean()
        # 7 configurations, each share within 4 binomial standard deviations (odds ~1e-4 each)
        assert ((fractions - p).abs() < 4 * np.sqrt(p * (1 - p) / n)).all(), (side, fractions)
    assert set(table["split"]) == {"train", "val", "test"}


def test_hash_is_pinned():
    """The rule is sha256 of the key: changing it would silently reshuffle every published split."""
    assert abs(group_hash(1, 1, 1) - int.from_bytes(__import__("hashlib").sha256(b"rh20t/cfg1/task0001/user0001").digest()[:8], "big") / 2**64) < 1e-15


def test_splits_csv_covers_every_converted_group(converted_root):
    table = pd.read_csv(converted_root / "splits.csv")
    assert list(table.columns) == COLUMNS
    groups = set()
    for cfg in range(1, 8):
        sidecar = pd.read_parquet(converted_root / f"rh20t_cfg{cfg}" / "meta/rh20t_episodes.parquet")
        groups |= set(sidecar[["cfg", "task", "user"]].itertuples(index=False, name=None))
    assert set(table[["cfg", "task", "user"]].itertuples(index=False, name=None)) == groups
    assert not table.duplicated(["cfg", "task", "user"]).any()
    pd.testing.assert_frame_equal(table, splits_table(groups), check_dtype=False)
