"""One split hash for every split: pinned values, and the same held-out groups as the rule it replaced."""

from __future__ import annotations

import hashlib

import numpy as np

from converters.rh20t.splits import group_hash
from lerobot_kepler.data.datasets import hash_split
from lerobot_kepler.spec.split_hash import HELD_OUT_FRACTION, unit_hash


def test_the_hash_is_pinned():
    """Changing the rule would silently reshuffle every published split (and every splits.csv's hash_u)."""
    assert unit_hash("rh20t/cfg1/task0001/user0001") == group_hash(1, 1, 1) == 0.5190394139530861
    assert unit_hash("ds/episode_index=0") == 0.3143230751179365


def test_datasets_without_a_split_file_hold_out_the_groups_they_held_out_before():
    """The split of a dataset without a split file (and the MetaWorld recorder's splits.csv) used the first
    12 hex digits of sha256 / 16**12: the same number cut to 48 bits, so the two rules disagree only for a key
    whose first 6 bytes are exactly floor(0.3 * 2**48) = 0x4CCCCCCCCCCC (odds 2**-48 a key)."""
    def before(key: str) -> float:
        return int(hashlib.sha256(key.encode()).hexdigest()[:12], 16) / float(16**12)

    keys = [f"{name}/episode_index={i}" for name in ("rh20t_cfg3", "metaworld_reach", "ds") for i in range(4000)]
    assert [unit_hash(k) < HELD_OUT_FRACTION for k in keys] == [before(k) < HELD_OUT_FRACTION for k in keys]
    _, held = hash_split("ds", "episode_index", np.arange(4000))
    assert held.tolist() == [before(f"ds/episode_index={i}") < HELD_OUT_FRACTION for i in range(4000)]
