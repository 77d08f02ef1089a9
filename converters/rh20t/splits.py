"""Group-held-out train/validation/test split of converted RH20T data, one row per (cfg, task, user) group.

Rule: key = "rh20t/cfg{cfg}/task{task:04d}/user{user:04d}"; u = the project's split hash of the key
(lerobot_kepler.spec.split_hash: the first 8 bytes of sha256(key) / 2**64, in [0, 1), written as
`hash_u`); the group is "test" when u < 0.3, "val" when 0.3 <= u < 0.45, else "train". A group's split
depends on its key only, so it never changes when other scenes or groups are added or removed, and about
30% / 15% of each configuration's groups are test / validation (exactly so only in expectation: a
configuration with few groups can deviate).
"""

from __future__ import annotations

import os
from pathlib import Path

import pandas as pd

from lerobot_kepler.spec.split_hash import split_of_hash, unit_hash

COLUMNS = ["cfg", "task", "user", "split", "group_key", "hash_u"]


def group_key(cfg: int, task: int, user: int) -> str:
    return f"rh20t/cfg{int(cfg)}/task{int(task):04d}/user{int(user):04d}"


def group_hash(cfg: int, task: int, user: int) -> float:
    return unit_hash(group_key(cfg, task, user))


def split_of(cfg: int, task: int, user: int) -> str:
    return split_of_hash(group_hash(cfg, task, user))


def splits_table(groups) -> pd.DataFrame:
    """DataFrame with COLUMNS for an iterable of (cfg, task, user), sorted, one row per group."""
    rows = [
        {"cfg": c, "task": t, "user": u, "split": split_of(c, t, u), "group_key": group_key(c, t, u), "hash_u": group_hash(c, t, u)}
        for c, t, u in sorted({(int(c), int(t), int(u)) for c, t, u in groups})
    ]
    return pd.DataFrame(rows, columns=COLUMNS)


def write_splits(out: Path) -> pd.DataFrame:
    """`<out>/splits.csv` over the groups of every converted dataset `<out>/rh20t_cfg*/`."""
    out = Path(out)
    groups = []
    for sidecar in sorted(out.glob("rh20t_cfg*/meta/rh20t_episodes.parquet")):
        frame = pd.read_parquet(sidecar, columns=["cfg", "task", "user"])
        groups.extend(frame.itertuples(index=False, name=None))
    table = splits_table(groups)
    tmp = out / "splits.csv.tmp"
    table.to_csv(tmp, index=False)
    os.replace(tmp, out / "splits.csv")
    return table
