"""`splits.csv` of recorded MetaWorld demonstrations: a group split with one group per env seed.

Each episode has its own seed, so the seed groups are the episodes. The split is assigned by the same
rule the Kepler tools apply to a dataset without an RH20T sidecar (`lerobot_kepler.data.datasets.hash_split`
over `episode_index`, keyed by the dataset folder's name), so `kepler-train` and
`kepler-pretrain-backbone` train on exactly the rows this file calls "train" and hold out the rest.

Recordings into one folder share its splits.csv (converters.episode_splits): each one replaces its own task's
rows and keeps the others (`merge_splits`); a folder whose splits.csv is another tool's (an RH20T group split)
is refused.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from converters import episode_splits
from lerobot_kepler.data.datasets import hash_split

COLUMNS = ["dataset", "task", "episode_index", "seed", "group_key", "split"]


def splits_table(task: str, seeds: list[int]) -> pd.DataFrame:
    """Rows of one task's dataset (folder name = task): episode i was recorded from seeds[i]."""
    episode_index = list(range(len(seeds)))
    groups, labels = hash_split(task, "episode_index", pd.Series(episode_index).to_numpy())
    return pd.DataFrame({"dataset": task, "task": task, "episode_index": episode_index, "seed": seeds,
                         "group_key": [f"metaworld/{task}/seed{s}" for s in seeds],
                         "split": labels}, columns=COLUMNS)


def foreign_split(out: Path) -> str | None:
    """Why OUT/splits.csv is not this recorder's to merge into (another tool's split, e.g. an RH20T
    conversion's group split), or None when it is absent or a MetaWorld episode split."""
    return episode_splits.foreign_split(out, COLUMNS)


def merge_splits(out: Path, task: str, seeds: list[int]) -> pd.DataFrame:
    """Replace `task`'s rows of OUT/splits.csv by its new ones, keeping every other dataset's, and write the
    file atomically (temp file + rename); the caller holds OUT's writer lock. Returns the merged table."""
    return episode_splits.merge_rows(out, task, splits_table(task, seeds))


def read_splits(out: Path) -> pd.DataFrame:
    return episode_splits.read_splits(out, COLUMNS)
