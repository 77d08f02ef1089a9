"""`splits.csv` of recorded MetaWorld demonstrations: a group split with one group per env seed.

Each episode has its own seed, so the seed groups are the episodes. The split is assigned by the same
rule the Kepler tools apply to a dataset without an RH20T sidecar (`lerobot_kepler.data.datasets.hash_split`
over `episode_index`, keyed by the dataset folder's name), so `kepler-train` and
`kepler-pretrain-backbone` train on exactly the rows this file calls "train" and hold out the rest.
"""

from __future__ import annotations

import os
from pathlib import Path

import pandas as pd

from lerobot_kepler.data.datasets import hash_split

SPLITS_FILE = "splits.csv"
COLUMNS = ["dataset", "task", "episode_index", "seed", "group_key", "split"]


def splits_table(task: str, seeds: list[int]) -> pd.DataFrame:
    """Rows of one task's dataset (folder name = task): episode i was recorded from seeds[i]."""
    episode_index = list(range(len(seeds)))
    groups, held_out = hash_split(task, "episode_index", pd.Series(episode_index).to_numpy())
    return pd.DataFrame({"dataset": task, "task": task, "episode_index": episode_index, "seed": seeds,
                         "group_key": [f"metaworld/{task}/seed{s}" for s in seeds],
                         "split": ["test" if h else "train" for h in held_out]}, columns=COLUMNS)


def write_splits(out: Path, tasks: list[tuple[str, list[int]]]) -> pd.DataFrame:
    table = pd.concat([splits_table(task, seeds) for task, seeds in tasks], ignore_index=True)
    tmp = Path(out) / (SPLITS_FILE + ".tmp")
    table.to_csv(tmp, index=False)
    os.replace(tmp, Path(out) / SPLITS_FILE)
    return table


def read_splits(out: Path) -> pd.DataFrame:
    path = Path(out) / SPLITS_FILE
    try:
        table = pd.read_csv(path)
    except (OSError, pd.errors.ParserError) as err:
        raise ValueError(f"{path}: cannot read the split file ({err})") from err
    missing = [c for c in COLUMNS if c not in table.columns]
    if missing:
        raise ValueError(f"{path}: lacks columns {missing}")
    return table
