"""The group split's hash: a group's key -> u in [0, 1); test below 0.3, validation in [0.3, 0.45), else train.

    u(key) = first 8 bytes of sha256(key) as a big-endian unsigned integer / 2**64

One rule for every split this project assigns: the RH20T converter's splits.csv (converters/rh20t/splits.py,
which also writes u as the `hash_u` column), the MetaWorld recorder's, and the split the Kepler tools give
a dataset without a split file (lerobot_kepler.data.datasets.hash_split). A group's split depends on its
key only, so it never changes when other groups are added or removed.

Three ways, so that every choice (objective, epochs, any knob) is made on validation groups and the test
groups are read only for the reported table. The validation band is carved from what was train, so a
group that was test under the former two-way rule (u < 0.3) is test still.
"""

from __future__ import annotations

import hashlib

TEST_FRACTION = 0.3  # about 30% of the groups are test (exactly so only in expectation)
VAL_FRACTION = 0.15  # about 15% are validation
HELD_OUT_FRACTION = TEST_FRACTION + VAL_FRACTION  # not train: never seen by any training stage
SPLITS = ("train", "val", "test")


def unit_hash(key: str) -> float:
    """sha256(key) -> [0, 1), uniform over keys."""
    return int.from_bytes(hashlib.sha256(key.encode()).digest()[:8], "big") / 2**64


def split_of_hash(u: float) -> str:
    """u in [0, 1) -> "test", "val" or "train"."""
    return "test" if u < TEST_FRACTION else "val" if u < HELD_OUT_FRACTION else "train"
