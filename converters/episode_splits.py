"""OUT/splits.csv shared by recordings into one folder: an episode split file, one row per recorded episode.

A recorder (converters.metaworld, converters.robosuite) writes the file the Kepler tools read as an episode
split (lerobot_kepler.data.datasets: columns dataset, episode_index, split, group_key). Recordings into one
folder merge: each replaces its own dataset's rows and keeps every other's (`merge_rows`), writing the file
atomically (temp file + rename) under the folder's writer lock; a folder whose splits.csv is another tool's
(an RH20T conversion's group split, or another recorder's columns) is refused, so its rows are never lost.
"""

from __future__ import annotations

import os
from pathlib import Path

import pandas as pd

SPLITS_FILE = "splits.csv"


def foreign_split(out: Path, columns: list[str]) -> str | None:
    """Why OUT/splits.csv is not this recorder's to merge into (it lacks one of `columns`), or None when it is
    absent or has them all."""
    path = Path(out) / SPLITS_FILE
    if not path.is_file():
        return None
    try:
        header = list(pd.read_csv(path, nrows=0).columns)
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as err:
        return f"{path}: cannot read the split file ({err})"
    if missing := [c for c in columns if c not in header]:
        return (f"{path}: another tool's split file (columns {', '.join(header)}; lacks {', '.join(missing)}); "
                "recording here would replace its rows: use another --out")
    return None


def read_splits(out: Path, columns: list[str]) -> pd.DataFrame:
    path = Path(out) / SPLITS_FILE
    try:
        table = pd.read_csv(path)
    except (OSError, pd.errors.ParserError) as err:
        raise ValueError(f"{path}: cannot read the split file ({err})") from err
    missing = [c for c in columns if c not in table.columns]
    if missing:
        raise ValueError(f"{path}: lacks columns {missing}")
    return table


def merge_rows(out: Path, dataset: str, rows: pd.DataFrame) -> pd.DataFrame:
    """Replace `dataset`'s rows of OUT/splits.csv by `rows` (columns: the file's), keeping every other dataset's;
    the caller holds OUT's writer lock. Returns the merged table."""
    path = Path(out) / SPLITS_FILE
    kept = []
    if path.is_file():
        old = read_splits(out, list(rows.columns))
        kept = [old[old["dataset"].astype(str) != dataset]]
    table = pd.concat([*kept, rows], ignore_index=True)
    tmp = path.with_name(SPLITS_FILE + ".tmp")
    table.to_csv(tmp, index=False)
    os.replace(tmp, path)
    return table
