"""One split hash for every split: pinned values, the same test groups as the rule it replaced, three disjoint sides."""

from __future__ import annotations

import hashlib

import numpy as np

from converters.rh20t.splits import group_hash
from lerobot_kepler.data.datasets import hash_split
from lerobot_kepler.spec.split_hash import TEST_FRACTION, VAL_FRACTION, split_of_hash, unit_hash


def test_the_hash_is_pinned():
    """Changing the rule would silently reshuffle every published split (and every splits.csv's hash_u)."""
    assert unit_hash("rh20t/cfg1/task0001/user0001") == group_hash(1, 1, 1) == 0.5190394139530861
    assert unit_hash("ds/episode_index=0") == 0.3143230751179365


def test_datasets_without_a_split_file_test_on_the_groups_they_held_out_before():
    """The validation band is carved from the train side, so every group that was held out is test still.
    The split of a dataset without a split file (and the MetaWorld recorder's splits.csv) used the first
    12 hex digits of sha256 / 16**12: the same number cut to 48 bits, so the two rules disagree only for a key
    whose first 6 bytes are exactly floor(0.3 * 2**48) = 0x4CCCCCCCCCCC (odds 2**-48 a key)."""
    def before(key: str) -> float:
        return int(hashlib.sha256(key.encode()).hexdigest()[:12], 16) / float(16**12)

    keys = [f"{name}/episode_index={i}" for name in ("rh20t_cfg3", "metaworld_reach", "ds") for i in range(4000)]
    assert [unit_hash(k) < TEST_FRACTION for k in keys] == [before(k) < TEST_FRACTION for k in keys]
    _, labels = hash_split("ds", "episode_index", np.arange(4000))
    assert (labels == "test").tolist() == [before(f"ds/episode_index={i}") < TEST_FRACTION for i in range(4000)]


def test_three_sides_in_their_proportions():
    """4000 uniform hashes: each side's share is within 4 binomial standard deviations of its fraction."""
    _, labels = hash_split("ds", "episode_index", np.arange(4000))
    n = len(labels)
    for side, p in [("test", TEST_FRACTION), ("val", VAL_FRACTION), ("train", 1 - TEST_FRACTION - VAL_FRACTION)]:
        assert abs((labels == side).mean() - p) < 4 * np.sqrt(p * (1 - p) / n), side
    assert [split_of_hash(u) for u in (0.0, TEST_FRACTION, TEST_FRACTION + VAL_FRACTION)] == ["test", "val", "train"]
