"""The held-out split's hash: a group's key -> a number in [0, 1); the group is held out below 0.3.

    u(key) = first 8 bytes of sha256(key) as a big-endian unsigned integer / 2**64

One rule for every split this project assigns: the RH20T converter's splits.csv (converters/rh20t/splits.py,
which also writes u as the `hash_u` column), the MetaWorld recorder's, and the split the Kepler tools give
a dataset without a split file (lerobot_kepler.data.datasets.hash_split). A group's split depends on its
key only, so it never changes when other groups are added or removed.
"""

from __future__ import annotations

import hashlib

HELD_OUT_FRACTION = 0.3  # about 30% of the groups are held out (exactly so only in expectation)


def unit_hash(key: str) -> float:
    """sha256(key) -> [0, 1), uniform over keys."""
    return int.from_bytes(hashlib.sha256(key.encode()).digest()[:8], "big") / 2**64
